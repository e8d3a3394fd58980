#!/usr/bin/env bash
# The container check (docs/daemon.md, "The container check"): builds the image, flies the
# demo in a container and the compose rig with a real Docker engine, then tears it all down.
#
#   bash tests/docker/check.sh            # .ci/run runs it after pytest
#
# Steps, each bounded by `timeout`:
#  1. tools: docker client, dockerd, docker compose / docker-compose and debootstrap;
#     missing ones are installed with apt-get when run as root (Debian: docker.io,
#     docker-compose, debootstrap).
#  2. engine: the one DOCKER_HOST (or /var/run/docker.sock) answers, else a private dockerd
#     (--storage-driver overlay2, or vfs where that fails; its own --data-root, --exec-root,
#     --pidfile and unix socket in a temporary directory), stopped on exit by its pid file
#     (OCTO_FTC_CHECK_STORAGE_DRIVER=vfs forces vfs). On a kernel with RT group
#     scheduling it gets --cpu-rt-runtime=500000, so a container may be given a real-time
#     budget (the daemon's SCHED_FIFO needs one there).
#  3. base image: python:3.11-slim if it can be pulled; else debootstrap --variant=minbase
#     bookworm from the apt mirror this host uses, cached as $OCTO_FTC_CACHE_DIR/base-bookworm.tar
#     (default /var/cache/octo-ftc; delete it to rebuild), plus this host's CA bundle named by
#     `cert =` in the image's /etc/pip.conf and without the EXTERNALLY-MANAGED marker, then
#     `docker import`. The host's http(s) pip index settings are passed to the build.
#  4. the project image, built twice (cold, then cached), and its size.
#  5. the demo: `docker run` with a bind mount docker creates as root, exit 0 required, side
#     by side with `ftc demo` on the host ($OCTO_FTC_DEMO_PAIRS pairs, default 2).
#  6. the compose rig with -p: waits for the daemon's container, then checks from the mounted
#     logs: the four isolations against truth.jsonl, no crash, clean stops, logs not owned by
#     root, a healthy HEALTHCHECK, and the scheduler the daemon got.
# Exit 0: passed, or "SKIPPED: why" when a step cannot run here (not root, apt refuses, no
# engine can start, no network for debootstrap); exit 1: a defect (a build that fails, a demo
# or daemon that exits non-zero, a wrong isolation, ...).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE_DIR="${OCTO_FTC_CACHE_DIR:-/var/cache/octo-ftc}"
SUITE=bookworm
PACKAGES=python3,python3-venv,python3-pip,ca-certificates
PAIRS="${OCTO_FTC_DEMO_PAIRS:-2}"
RT_RUNTIME_US=500000          # dockerd --cpu-rt-runtime: the budget of all containers
CONTAINER_RT_RUNTIME=400ms    # the daemon container's share (compose cpu_rt_runtime)
PROJECT="octo-ftc-check-$$"
IMAGE="octo-ftc:check-$$"
BASE_TAG="octo-ftc-base:$SUITE-check-$$"
T0=$SECONDS
WORK=""
PRIVATE_DOCKERD=0
RIG_UP=0
export DOCKER_BUILDKIT=0 COMPOSE_DOCKER_CLI_BUILD=0

say() { printf 'docker check [%4ds] %s\n' $((SECONDS - T0)) "$*"; }
skip() { say "SKIPPED: $*"; exit 0; }
fail() { say "FAILED: $*"; exit 1; }
now() { date +%s.%N; }
since() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$(now)"; }

cleanup() {
    local code=$?
    trap - EXIT INT TERM
    if [ "$RIG_UP" = 1 ]; then
        (cd "$WORK/rig" && timeout 120 "${COMPOSE[@]}" -p "$PROJECT" down -v --remove-orphans \
            >/dev/null 2>&1) || say "warning: compose down failed"
    fi
    if [ -n "${DOCKER_READY:-}" ] && [ "$PRIVATE_DOCKERD" = 0 ]; then
        # a shared engine: leave nothing of ours behind
        timeout 120 docker rmi -f "$IMAGE" "$BASE_TAG" >/dev/null 2>&1 || true
    fi
    if [ "$PRIVATE_DOCKERD" = 1 ] && [ -f "$WORK/dockerd.pid" ]; then
        local pid
        pid="$(cat "$WORK/dockerd.pid")"
        kill -TERM "$pid" 2>/dev/null
        for _ in $(seq 60); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        if kill -0 "$pid" 2>/dev/null; then
            say "warning: dockerd $pid did not stop in 30 s; killing it"
            kill -KILL "$pid" 2>/dev/null
            sleep 1
        fi
        say "private dockerd $pid stopped"
        if [ "${DOCKER0_BEFORE:-1}" = 0 ] && ip link show docker0 >/dev/null 2>&1; then
            ip link delete docker0 2>/dev/null  # the bridge it made
        fi
    fi
    if [ -n "$WORK" ] && [ -d "$WORK" ]; then
        # mounts the engine may have left (netns, shm) before removing its directories
        grep -o " $WORK/[^ ]*" /proc/mounts | sort -r | while read -r m; do umount -l "$m" 2>/dev/null; done
        rm -rf "$WORK"
    fi
    exit "$code"
}
trap cleanup EXIT
trap 'say "interrupted"; exit 1' INT TERM

# ------------------------------------------------------------------ 1. tools
one_check_at_a_time() {
    # two runs on one machine would fight over docker0, the cgroups and the cache
    local lock=/run/lock/octo-ftc-docker-check.lock
    mkdir -p /run/lock 2>/dev/null
    if { exec 9>"$lock"; } 2>/dev/null; then
        flock -w 1200 9 || skip "another container check still holds $lock after 20 min"
    fi
}

install_tools() {
    local missing=()
    command -v docker >/dev/null || missing+=(docker.io)
    command -v dockerd >/dev/null || missing+=(docker.io)
    if ! docker compose version >/dev/null 2>&1 && ! command -v docker-compose >/dev/null; then
        missing+=(docker-compose)
    fi
    command -v debootstrap >/dev/null || missing+=(debootstrap)
    if [ ${#missing[@]} -gt 0 ]; then
        local pkgs
        pkgs="$(printf '%s\n' "${missing[@]}" | sort -u | tr '\n' ' ' | sed 's/ $//')"
        [ "$(id -u)" = 0 ] || skip "missing $pkgs and not root (apt-get install $pkgs)"
        command -v apt-get >/dev/null || skip "missing $pkgs and no apt-get here"
        say "installing $pkgs with apt-get"
        timeout 300 apt-get update -qq >"$WORK/apt.log" 2>&1 \
            || skip "apt-get update failed: $(tail -n 2 "$WORK/apt.log" | tr '\n' ' ')"
        # shellcheck disable=SC2086
        DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y -qq $pkgs >>"$WORK/apt.log" 2>&1 \
            || skip "apt-get install $pkgs failed: $(tail -n 2 "$WORK/apt.log" | tr '\n' ' ')"
    fi
    if docker compose version >/dev/null 2>&1; then
        COMPOSE=(docker compose)
    else
        COMPOSE=(docker-compose)
    fi
    say "tools: $(docker --version 2>&1 | head -n 1); $("${COMPOSE[@]}" version 2>&1 | head -n 1)"
}

# ------------------------------------------------------------------ 2. engine
start_engine() {
    if timeout 20 docker info >/dev/null 2>&1; then
        DOCKER_READY=1
        say "using the running engine (${DOCKER_HOST:-unix:///var/run/docker.sock})"
        return
    fi
    command -v dockerd >/dev/null || skip "no engine answers and there is no dockerd"
    [ "$(id -u)" = 0 ] || skip "no engine answers and a private dockerd needs root"
    local rt=()
    if [ -f /sys/fs/cgroup/cpu/cpu.rt_runtime_us ]; then
        RT_GROUP_SCHED=1
        # OCTO_FTC_CHECK_RT_BUDGET=0: no budget, to see the daemon fly without SCHED_FIFO and say why
        [ "${OCTO_FTC_CHECK_RT_BUDGET:-1}" = 0 ] || rt=(--cpu-rt-runtime="$RT_RUNTIME_US")
    fi
    export DOCKER_HOST="unix://$WORK/docker.sock"
    DOCKER0_BEFORE=$(ip link show docker0 >/dev/null 2>&1 && echo 1 || echo 0)
    # overlay2 where the kernel has overlayfs (containers start and go in well under a
    # second), else vfs (a full copy of the image per container); each with the real-time
    # budget first, then without it
    local drivers="${OCTO_FTC_CHECK_STORAGE_DRIVER:-}" driver budget
    [ -n "$drivers" ] || drivers="$(grep -qw overlay /proc/filesystems && echo "overlay2 vfs" || echo vfs)"
    for driver in $drivers; do
        for budget in "${rt[@]}" ""; do
            PRIVATE_DOCKERD=1
            rm -rf "$WORK/data" "$WORK/exec"
            dockerd --storage-driver "$driver" --data-root "$WORK/data" --exec-root "$WORK/exec" \
                --pidfile "$WORK/dockerd.pid" --host "$DOCKER_HOST" ${budget:+"$budget"} \
                >"$WORK/dockerd.log" 2>&1 &
            local pid=$!
            for _ in $(seq 60); do
                if timeout 5 docker info >/dev/null 2>&1; then
                    DOCKER_READY=1
                    RT_BUDGET=$([ -n "$budget" ] && echo 1 || echo 0)
                    STORAGE_DRIVER="$driver"
                    say "private dockerd $pid on $DOCKER_HOST ($driver${budget:+, $budget})"
                    return
                fi
                kill -0 "$pid" 2>/dev/null || break
                sleep 1
            done
            kill -TERM "$pid" 2>/dev/null; wait "$pid" 2>/dev/null
            PRIVATE_DOCKERD=0
            say "dockerd did not start with $driver ${budget:-} ($(tail -n 1 "$WORK/dockerd.log"))"
        done
    done
    skip "cannot start a private dockerd: $(tail -n 3 "$WORK/dockerd.log" | tr '\n' ' ')"
}

# ------------------------------------------------------------------ 3. base image
host_mirror() {
    # the Debian mirror this host's apt uses (one-line and deb822 sources), for $SUITE
    python3 - "$@" <<'EOF'
import glob, re
entries = []
for path in ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*.list"))]:
    try:
        for line in open(path, encoding="utf-8"):
            line = re.sub(r"\[[^]]*\]", " ", line.split("#", 1)[0]).split()
            if len(line) >= 4 and line[0] == "deb":
                entries.append((line[1], [line[2]], line[3:]))
    except OSError:
        pass
for path in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")):
    for stanza in open(path, encoding="utf-8").read().split("\n\n"):
        fields = {}
        for line in stanza.splitlines():
            if ":" in line and not line.startswith(("#", " ")):
                key, value = line.split(":", 1)
                fields[key.strip().lower()] = value.split()
        if "deb" in fields.get("types", []) and fields.get("enabled", ["yes"]) != ["no"]:
            for uri in fields.get("uris", []):
                entries.append((uri, fields.get("suites", []), fields.get("components", [])))
for uri, suites, components in entries:
    # a Debian release suite (not -security / -updates) with the main component
    if "main" in components and any("-" not in s and "/" not in s for s in suites):
        print(uri.rstrip("/"))
        break
EOF
}

host_ca_bundle() {
    local cert
    cert="${PIP_CERT:-}"
    [ -n "$cert" ] || cert="$(pip_config | sed -n "s/^global\.cert='\(.*\)'$/\1/p" | head -n 1)"
    [ -n "$cert" ] || cert=/etc/ssl/certs/ca-certificates.crt
    [ -f "$cert" ] && echo "$cert"
}

pip_config() {
    if command -v pip3 >/dev/null; then pip3 config list 2>/dev/null
    else python3 -m pip config list 2>/dev/null; fi
}

pip_build_args() {
    # the host's package index settings, as build arguments (file:// ones cannot be seen
    # from inside the build and are left out)
    PIP_ARGS=()
    local key value urls
    for key in index-url extra-index-url trusted-host; do
        local env_name="PIP_$(echo "$key" | tr 'a-z-' 'A-Z_')"
        value="${!env_name:-}"
        [ -n "$value" ] || value="$(pip_config | sed -n "s/^global\.$key='\(.*\)'$/\1/p" | head -n 1)"
        [ -n "$value" ] || continue
        if [ "$key" = trusted-host ]; then
            urls="$value"
        else
            urls="$(printf '%s\n' $value | grep -E '^https?://' | tr '\n' ' ' | sed 's/ $//')"
            [ "$urls" = "$value" ] || say "pip $key: leaving out what the build cannot reach: $value"
        fi
        [ -n "$urls" ] && PIP_ARGS+=(--build-arg "$env_name=$urls")
    done
}

base_image() {
    if timeout 90 docker pull -q python:3.11-slim >"$WORK/pull.log" 2>&1; then
        BASE=python:3.11-slim
        say "base image: python:3.11-slim (pulled)"
        return
    fi
    say "python:3.11-slim cannot be pulled ($(tail -n 1 "$WORK/pull.log")); a debootstrap base instead"
    local mirror tar stamp
    mirror="$(host_mirror)"
    [ -n "$mirror" ] || skip "no Debian mirror in this host's apt sources for debootstrap"
    tar="$CACHE_DIR/base-$SUITE.tar"
    stamp="$SUITE $mirror $PACKAGES minbase"
    if [ -f "$tar" ] && [ "$(cat "$tar.stamp" 2>/dev/null)" = "$stamp" ]; then
        say "debootstrap cache: $tar"
    else
        command -v debootstrap >/dev/null || skip "no debootstrap"
        [ "$(id -u)" = 0 ] || skip "debootstrap needs root"
        mkdir -p "$CACHE_DIR" || skip "cannot create the cache directory $CACHE_DIR"
        say "debootstrap $SUITE from $mirror (cached in $tar afterwards)"
        local t
        t="$(now)"
        timeout 900 debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$WORK/rootfs" \
            "$mirror" >"$WORK/debootstrap.log" 2>&1 \
            || skip "debootstrap from $mirror failed (no network to it?): $(tail -n 2 "$WORK/debootstrap.log" | tr '\n' ' ')"
        rm -rf "$WORK"/rootfs/var/cache/apt/archives/*.deb "$WORK"/rootfs/var/lib/apt/lists/*
        tar --numeric-owner -C "$WORK/rootfs" -cf "$tar.partial" . && mv "$tar.partial" "$tar" \
            && echo "$stamp" >"$tar.stamp" || fail "cannot write $tar"
        rm -rf "$WORK/rootfs"
        say "debootstrap took $(since "$t") s"
    fi
    mkdir "$WORK/base"
    tar --numeric-owner -C "$WORK/base" -xpf "$tar" || fail "cannot unpack $tar"
    local ca
    ca="$(host_ca_bundle)" || skip "no CA bundle on this host for pip in the image"
    cp "$ca" "$WORK/base/etc/ssl/certs/octo-ftc-host-ca.crt"
    printf '[global]\ncert = /etc/ssl/certs/octo-ftc-host-ca.crt\n' >"$WORK/base/etc/pip.conf"
    rm -f "$WORK"/base/usr/lib/python3*/EXTERNALLY-MANAGED
    tar --numeric-owner -C "$WORK/base" -c . | timeout 300 docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'CMD ["python3"]' - "$BASE_TAG" >/dev/null || fail "docker import of the base failed"
    rm -rf "$WORK/base"
    BASE="$BASE_TAG"
    say "base image: $BASE (debootstrap $SUITE, CA bundle $ca)"
}

# ------------------------------------------------------------------ 4. build
build_image() {
    pip_build_args
    local t
    t="$(now)"
    timeout 1200 docker build --build-arg "BASE_IMAGE=$BASE" "${PIP_ARGS[@]}" -t "$IMAGE" "$ROOT" \
        >"$WORK/build.log" 2>&1 || { tail -n 30 "$WORK/build.log"; fail "docker build failed"; }
    BUILD_COLD_S="$(since "$t")"
    t="$(now)"
    timeout 600 docker build --build-arg "BASE_IMAGE=$BASE" "${PIP_ARGS[@]}" -t "$IMAGE" "$ROOT" \
        >"$WORK/build2.log" 2>&1 || { tail -n 30 "$WORK/build2.log"; fail "the cached docker build failed"; }
    BUILD_CACHED_S="$(since "$t")"
    grep -q "Using cache" "$WORK/build2.log" || say "warning: the second build used no cache"
    IMAGE_MB="$(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f", $1 / 1e6}')"
    BASE_MB="$(docker image inspect -f '{{.Size}}' "$BASE" | awk '{printf "%.0f", $1 / 1e6}')"
    say "image $IMAGE: $IMAGE_MB MB (base $BASE_MB MB); build ${BUILD_COLD_S} s cold, ${BUILD_CACHED_S} s cached"
}

# ------------------------------------------------------------------ 5. demo
summary_field() {  # summary.json of DIR, field
    python3 -c "import json, sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$1/summary.json" "$2"
}

median() { python3 -c "import statistics, sys; print(f'{statistics.median(map(float, sys.argv[1:])):.2f}')" "$@"; }

check_kernels_in_image() {  # [UID:GID]: the SITL's numba kernels load from the image, none compiles
    local user=() who="the image user" log
    if [ -n "$1" ]; then user=(--user "$1"); who="--user $1"; fi
    log="$WORK/warm-up-${1:-image}"
    timeout 300 docker run --rm "${user[@]}" --entrypoint octo-ftc-entrypoint "$IMAGE" \
        python3 -m sitl.warmup --json >"$log.json" 2>"$log.err" \
        || { tail -n 20 "$log.err"; fail "python -m sitl.warmup as $who failed"; }
    python3 - "$log.json" >"$log.verdict" 2>&1 <<'PY' || { cat "$log.json" "$log.verdict"; fail "the image's numba cache misses kernels ($who)"; }
import json, sys
r = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
print(f"{r['loaded']} loaded, {r['compiled']} compiled, in {r['wall_s']} s")
sys.exit(r["compiled"] != 0)
PY
    say "the SITL's kernels in the image ($who): $(cat "$log.verdict")"
}

run_demos() {
    local host_ftc=""
    if command -v ftc >/dev/null; then host_ftc="$(command -v ftc)"
    elif [ -x "$ROOT/.venv/bin/ftc" ]; then host_ftc="$ROOT/.venv/bin/ftc"; fi
    [ -n "$host_ftc" ] || say "no ftc on this host: the demo runs in the container only"
    local i t c_total=() c_flight=() h_total=() h_flight=()
    for i in $(seq "$PAIRS"); do
        # a directory that does not exist yet: docker creates it as root for the mount
        t="$(now)"
        timeout 600 docker run --rm -v "$WORK/demo-c$i:/work/ftc-demo" "$IMAGE" >"$WORK/demo-c$i.log" 2>&1
        local code=$?
        c_total+=("$(since "$t")")
        [ "$code" = 0 ] || { tail -n 25 "$WORK/demo-c$i.log"; fail "the demo container exited $code"; }
        [ "$(stat -c %u "$WORK/demo-c$i/summary.json")" != 0 ] || fail "the demo wrote its files as root"
        c_flight+=("$(summary_field "$WORK/demo-c$i" wall_time_s)")
        if [ -n "$host_ftc" ]; then
            t="$(now)"
            timeout 600 "$host_ftc" demo --out "$WORK/demo-h$i" >"$WORK/demo-h$i.log" 2>&1 \
                || { tail -n 25 "$WORK/demo-h$i.log"; fail "ftc demo on the host failed"; }
            h_total+=("$(since "$t")")
            h_flight+=("$(summary_field "$WORK/demo-h$i" wall_time_s)")
        fi
    done
    t="$(now)"
    timeout 120 docker run --rm "$IMAGE" --help >/dev/null 2>&1 || fail "docker run $IMAGE --help failed"
    say "demo in the container: exit 0, $(grep -o 'OK: .*' "$WORK/demo-c1.log" | head -n 1)"
    say "a container's own cost (docker run --rm $IMAGE --help): $(since "$t") s"
    check_kernels_in_image ""
    check_kernels_in_image 4321:4321
    t="$(now)"
    timeout 300 docker run --rm --user 4321:4321 "$IMAGE" simulate --scenario paper-iros2015 \
        --out /tmp/sim --json >"$WORK/user.log" 2>&1 \
        || { tail -n 20 "$WORK/user.log"; fail "ftc simulate as an arbitrary --user failed"; }
    say "ftc simulate as --user 4321:4321 (the numba cache copied): exit 0 in $(since "$t") s"
    say "demo wall time, container: flight ${c_flight[*]} s, docker run ${c_total[*]} s"
    if [ -n "$host_ftc" ]; then
        say "demo wall time, host:      flight ${h_flight[*]} s, process ${h_total[*]} s"
        local cf hf ct ht
        cf="$(median "${c_flight[@]}")"; hf="$(median "${h_flight[@]}")"
        ct="$(median "${c_total[@]}")"; ht="$(median "${h_total[@]}")"
        say "demo medians of $PAIRS: flight $cf s container / $hf s host ($(python3 -c "print(f'{$cf / $hf:.2f}')")x); whole run $ct s / $ht s ($(python3 -c "print(f'{$ct / $ht:.2f}')")x)"
        python3 -c "import sys; sys.exit(0 if $cf <= 1.2 * $hf else 1)" \
            || say "warning: the container's flight took more than 20 % longer than the host's (a shared machine?)"
    fi
}

# ------------------------------------------------------------------ 6. compose rig
free_udp_port() {
    python3 -c "import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(('', 0)); print(s.getsockname()[1])"
}

run_rig() {
    mkdir -p "$WORK/rig"
    cp "$ROOT/docker-compose.yml" "$WORK/rig/"
    export OCTO_FTC_IMAGE="$IMAGE" OCTO_FTC_SITL_PORT OCTO_FTC_GCS_PORT
    OCTO_FTC_SITL_PORT="$(free_udp_port)"
    OCTO_FTC_GCS_PORT="$(free_udp_port)"
    EXPECT_FIFO=1
    if [ "${RT_GROUP_SCHED:-0}" = 1 ] || [ -f /sys/fs/cgroup/cpu/cpu.rt_runtime_us ]; then
        if [ "${RT_BUDGET:-0}" = 1 ]; then
            export OCTO_FTC_CPU_RT_RUNTIME="$CONTAINER_RT_RUNTIME"
        else
            EXPECT_FIFO=0  # RT group scheduling without a budget for containers
        fi
    fi
    local t cid code status health
    t="$(now)"
    RIG_UP=1
    (cd "$WORK/rig" && timeout 300 "${COMPOSE[@]}" -p "$PROJECT" up -d --no-build) >"$WORK/rig/up.log" 2>&1 \
        || { tail -n 20 "$WORK/rig/up.log"
             (cd "$WORK/rig" && "${COMPOSE[@]}" -p "$PROJECT" logs --no-color 2>&1 | tail -n 40)
             fail "compose up failed"; }
    cid="$(cd "$WORK/rig" && "${COMPOSE[@]}" -p "$PROJECT" ps -q daemon)"
    [ -n "$cid" ] || fail "compose started no daemon container"
    # wait for the daemon's container (the injector exits early by design), noting its health
    HEALTHY=0
    for _ in $(seq 600); do
        status="$(docker inspect -f '{{.State.Status}}' "$cid" 2>/dev/null)"
        health="$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{end}}' "$cid" 2>/dev/null)"
        [ "$health" = healthy ] && HEALTHY=1
        [ "$status" = exited ] || [ "$status" = dead ] && break
        sleep 0.5
    done
    code="$(timeout 30 docker wait "$cid")" || fail "the daemon's container did not stop within 5 min"
    (cd "$WORK/rig" && "${COMPOSE[@]}" -p "$PROJECT" logs --no-color) >"$WORK/rig/compose.log" 2>&1
    RIG_S="$(since "$t")"
    [ "$code" = 0 ] || { tail -n 30 "$WORK/rig/compose.log"; fail "the daemon's container exited $code"; }
    local sitl injector
    sitl="$(cd "$WORK/rig" && "${COMPOSE[@]}" -p "$PROJECT" ps -q sitl)"
    injector="$(cd "$WORK/rig" && "${COMPOSE[@]}" -p "$PROJECT" ps -q injector)"
    [ "$(timeout 60 docker wait "$sitl")" = 0 ] || { tail -n 30 "$WORK/rig/compose.log"; fail "the SITL container did not exit 0"; }
    [ "$(docker inspect -f '{{.State.ExitCode}}' "$injector")" = 0 ] || fail "the injector did not exit 0"
    if [ "$HEALTHY" = 0 ]; then
        docker inspect -f '{{json .State.Health}}' "$cid" | tail -c 600
        fail "the daemon's container never reported healthy while it ran"
    fi
    [ "$(stat -c %u "$WORK/rig/ftc-logs/daemon/events.jsonl")" != 0 ] || fail "the daemon wrote its logs as root"
    check_rig_logs "$WORK/rig/ftc-logs" || { tail -n 30 "$WORK/rig/compose.log"; fail "the rig's flight is wrong"; }
    (cd "$WORK/rig" && timeout 120 "${COMPOSE[@]}" -p "$PROJECT" down -v --remove-orphans) >/dev/null 2>&1 \
        || fail "compose down failed"
    RIG_UP=0
    say "compose rig: flown and torn down in $RIG_S s"
}

check_rig_logs() {  # LOG_DIR: the four isolations against the truth, no crash, the scheduler
    EXPECT_FIFO="$EXPECT_FIFO" python3 - "$1" <<'EOF'
import json, os, sys
from pathlib import Path

logs = Path(sys.argv[1])
def read(path):
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
truth, events = read(logs / "sitl" / "truth.jsonl"), read(logs / "daemon" / "events.jsonl")
problems = []
injected = [(r["motor"], r["t_s"]) for r in truth if r["kind"] == "fault_injected"]
isolated = [(e["motor"], e["t_s"]) for e in events if e["kind"] == "fault_isolated"]
if [m for m, _ in injected] != [6, 2, 4, 8]:
    problems.append(f"truth.jsonl: injected {injected}, expected motors 6, 2, 4, 8")
if [m for m, _ in isolated] != [m for m, _ in injected]:
    problems.append(f"isolated {isolated} against injected {injected}")
elif any(ti < tj for (_, ti), (_, tj) in zip(isolated, injected)):
    problems.append(f"an isolation before its injection: {isolated} / {injected}")
if any(r["kind"] == "crash" for r in truth):
    problems.append("truth.jsonl records a crash")
if not any(e["kind"] == "landed" for e in events):
    problems.append("the daemon never saw the landing")
stopped = [e for e in events if e["kind"] == "stopped"]
if not stopped:
    problems.append("no stopped event")
    scheduler, note = "?", None
else:
    scheduler, note = stopped[-1].get("scheduler"), stopped[-1].get("scheduler_note")
    if not stopped[-1].get("vehicle_signed") or stopped[-1].get("vehicle_unsigned"):
        problems.append("the vehicle link was not signed (keys service, --signing-key-file): "
                        f"signed {stopped[-1].get('vehicle_signed')}, "
                        f"unsigned packets {stopped[-1].get('vehicle_unsigned')}")
if not problems:
    print(f"docker check        isolations: {len(isolated)} of {len(injected)} correct "
          f"({', '.join(f'{m} at {t:.3f} s' for m, t in isolated)}); no crash; vehicle link signed")
print(f"docker check        daemon scheduler: {scheduler}" + (f" ({note})" if note else ""))
if scheduler != "fifo:10":
    if os.environ["EXPECT_FIFO"] == "1":
        problems.append(f"the daemon ran with {scheduler}, not SCHED_FIFO 10, although the "
                        f"container was given CAP_SYS_NICE and a real-time budget: {note}")
    elif not note:
        problems.append("the daemon ran without SCHED_FIFO and did not say why")
for p in problems:
    print(f"docker check        problem: {p}")
sys.exit(1 if problems else 0)
EOF
}

# ------------------------------------------------------------------ main
WORK="$(mktemp -d /tmp/octo-ftc-check.XXXXXX)"
one_check_at_a_time
install_tools
start_engine
base_image
build_image
run_demos
run_rig
say "PASSED in $((SECONDS - T0)) s (storage driver ${STORAGE_DRIVER:-of the running engine}): image $IMAGE_MB MB, build ${BUILD_COLD_S} s cold / ${BUILD_CACHED_S} s cached"
