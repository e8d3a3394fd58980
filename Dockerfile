# octo-ftc: the daemon, the SITL and the tools in one image; the entrypoint is `ftc`.
#   docker build -t octo-ftc .
#   docker run --rm -v "$PWD/ftc-demo:/work/ftc-demo" octo-ftc            # ftc demo
#   docker run --rm octo-ftc run --connect udpout:VEHICLE_HOST:14560      # the daemon
# docker-compose.yml runs SITL, injector and daemon as separate containers (docs/daemon.md).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY pyproject.toml README.md ./
COPY mixers ./mixers
COPY sitl ./sitl
COPY ftc_service ./ftc_service
RUN pip install . \
 # compile numba's kernels into the image's cache and check the install: a short simulate
 && ftc simulate --scenario paper-iros2015 --out /tmp/warm-up --json > /dev/null \
 && rm -rf /tmp/warm-up

WORKDIR /work
# UDP ports: 14560 the SITL's vehicle link, 14550 the usual ground-station port
EXPOSE 14560/udp 14550/udp
ENTRYPOINT ["ftc"]
CMD ["demo", "--out", "/work/ftc-demo"]
