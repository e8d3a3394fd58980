# Test rig: the SITL, an injector and the daemon as separate containers (docs/daemon.md).
#   docker compose up --build     # flies the paper's scenario; logs in ./ftc-logs
# sitl: the vehicle with the paper scenario's plant settings (its defaults), lockstep (swap
#   --lockstep for --realtime to fly at wall-clock speed);
# injector: the paper's four failures by MAV_CMD_INJECT_FAILURE, each sent at once with the
#   application time T (param5), which the SITL applies at exactly simulated time T;
# ftc: the daemon, started once the injector is done; its GCS link goes to port 14550 of the
#   host (QGroundControl / MAVProxy there see the vehicle and the daemon's STATUSTEXT); it
#   runs under SCHED_FIFO (FTC_RT_PRIORITY, granted by cap_add SYS_NICE; docs/daemon.md).
name: octo-ftc

services:
  sitl:
    build: .
    image: octo-ftc:latest
    command: ["sitl", "--listen", "udpin:0.0.0.0:14560", "--lockstep", "--seed", "1",
              "--log-dir", "/logs/sitl", "--stop-at", "75"]
    ports:
      - "14560:14560/udp"
    volumes:
      - ./ftc-logs:/logs

  injector:
    image: octo-ftc:latest
    depends_on:
      - sitl
    entrypoint: ["sh", "-c"]
    command:
      - >-
        ftc inject --motor 6 --at 33.73 --lead 75 --timeout 60 --connect udpout:sitl:14560 &&
        ftc inject --motor 2 --at 41.05 --lead 75 --timeout 60 --connect udpout:sitl:14560 &&
        ftc inject --motor 4 --at 49.2 --lead 75 --timeout 60 --connect udpout:sitl:14560 &&
        ftc inject --motor 8 --at 57.6 --lead 75 --timeout 60 --connect udpout:sitl:14560

  ftc:
    image: octo-ftc:latest
    depends_on:
      injector:
        condition: service_completed_successfully
    command: ["run", "--connect", "udpout:sitl:14560", "--gcs", "udpout:host.docker.internal:14550",
              "--log-dir", "/logs/ftc", "--stop-at", "75"]
    environment:
      FTC_FLIGHT__TAKEOFF_S: "15.0"
      FTC_FLIGHT__ALTITUDE_M: "1.0"
      FTC_FLIGHT__LAND_S: "68.0"
      FTC_RT_PRIORITY: "10"
    cap_add:
      - SYS_NICE
    extra_hosts:
      - "host.docker.internal:host-gateway"
    volumes:
      - ./ftc-logs:/logs
