# Test rig: the SITL, an injector and the daemon as separate containers (docs/daemon.md).
# Valid for Compose v2 (`docker compose`) and docker-compose 1.29; the project name is
# given with -p. The injector exits as soon as its four commands are ACKed, so wait for
# the daemon's container, not for the first one to exit:
#   docker compose -p octo-ftc build
#   docker compose -p octo-ftc up -d && docker wait "$(docker compose -p octo-ftc ps -q daemon)"
#   docker compose -p octo-ftc logs daemon; docker compose -p octo-ftc down
# (`docker-compose` for 1.29); logs in ./ftc-logs/sitl and ./ftc-logs/daemon.
# sitl: the vehicle with the paper scenario's plant settings (its defaults), lockstep (swap
#   --lockstep for --realtime to fly at wall-clock speed);
# injector: the paper's four failures by MAV_CMD_INJECT_FAILURE, each sent at once with the
#   application time T (param5), which the SITL applies at exactly simulated time T;
# daemon: started once the injector is done; its GCS link goes to port 14550 of the host
#   (QGroundControl / MAVProxy there see the vehicle and the daemon's STATUSTEXT); it asks
#   for SCHED_FIFO 10 (FTC_RT_PRIORITY with cap_add SYS_NICE). On a kernel with RT group
#   scheduling (cgroup v1, cpu.rt_runtime_us present) a container also needs a real-time
#   budget: start dockerd with --cpu-rt-runtime=500000 and set OCTO_FTC_CPU_RT_RUNTIME=400ms
#   (0ms, the default, gives none). Without it the daemon flies with normal scheduling and
#   says so (stderr, and scheduler / scheduler_note in its `stopped` event).
# Variables (shell or ./.env): OCTO_FTC_IMAGE (octo-ftc:latest), OCTO_FTC_SITL_PORT (14560,
#   the host port of the SITL), OCTO_FTC_GCS_PORT (14550), OCTO_FTC_CPU_RT_RUNTIME (0ms).
# MAVLink signing: the vehicle link is signed. The keys service writes a random passphrase
#   to ./ftc-logs/signing.key once (`ftc keygen --if-missing`, kept across runs; delete it
#   for a new key) and the sitl, the injector and the daemon sign with it
#   (--signing-key-file, docs/link.md); a ground station on the daemon's GCS link stays
#   unsigned (MAVProxy: `signing key WORD` with the word in that file, on a signed link).

services:
  keys:
    build: .
    image: ${OCTO_FTC_IMAGE:-octo-ftc:latest}
    command: ["keygen", "/logs/signing.key", "--if-missing"]
    volumes:
      - ./ftc-logs:/logs

  sitl:
    image: ${OCTO_FTC_IMAGE:-octo-ftc:latest}
    depends_on:
      keys:
        condition: service_completed_successfully
    command: ["sitl", "--listen", "udpin:0.0.0.0:14560", "--lockstep", "--seed", "1",
              "--signing-key-file", "/logs/signing.key",
              "--log-dir", "/logs/sitl", "--stop-at", "75"]
    ports:
      - "${OCTO_FTC_SITL_PORT:-14560}:14560/udp"
    volumes:
      - ./ftc-logs:/logs

  injector:
    image: ${OCTO_FTC_IMAGE:-octo-ftc:latest}
    depends_on:
      - sitl
    entrypoint: ["octo-ftc-entrypoint", "sh", "-c"]
    command:
      - >-
        ftc inject --motor 6 --at 33.73 --lead 75 --timeout 60 --connect udpout:sitl:14560
        --signing-key-file /logs/signing.key &&
        ftc inject --motor 2 --at 41.05 --lead 75 --timeout 60 --connect udpout:sitl:14560
        --signing-key-file /logs/signing.key &&
        ftc inject --motor 4 --at 49.2 --lead 75 --timeout 60 --connect udpout:sitl:14560
        --signing-key-file /logs/signing.key &&
        ftc inject --motor 8 --at 57.6 --lead 75 --timeout 60 --connect udpout:sitl:14560
        --signing-key-file /logs/signing.key
    volumes:
      - ./ftc-logs:/logs

  daemon:
    image: ${OCTO_FTC_IMAGE:-octo-ftc:latest}
    depends_on:
      injector:
        condition: service_completed_successfully
    command: ["run", "--connect", "udpout:sitl:14560", "--signing-key-file", "/logs/signing.key",
              "--gcs", "udpout:host.docker.internal:${OCTO_FTC_GCS_PORT:-14550}",
              "--log-dir", "/logs/daemon", "--stop-at", "75"]
    environment:
      FTC_FLIGHT__TAKEOFF_S: "15.0"
      FTC_FLIGHT__ALTITUDE_M: "1.0"
      FTC_FLIGHT__LAND_S: "68.0"
      FTC_RT_PRIORITY: "10"
      FTC_GCS_ALLOW_INJECT: "true"
    cap_add:
      - SYS_NICE
    cpu_rt_runtime: ${OCTO_FTC_CPU_RT_RUNTIME:-0ms}
    healthcheck:
      test: ["CMD", "octo-ftc-healthcheck"]
      interval: 2s
      timeout: 3s
      retries: 3
      start_period: 30s
    extra_hosts:
      - "host.docker.internal:host-gateway"
    volumes:
      - ./ftc-logs:/logs
