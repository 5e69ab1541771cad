# The GCS with its embedded models installed. Build: docker build -t tar-gcs .
# Run:   docker run --rm -p 8000:8000 -p 8081:8081 -p 14540:14540/udp -e TAR_GCS_TOKEN=... tar-gcs
# (No Docker engine runs on the project's development machines, so this file is not exercised by CI.)
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive PIP_NO_CACHE_DIR=1 TAR_GCS_MODELS_DIR=/opt/tar-gcs/models
RUN apt-get update \
 && apt-get install -y --no-install-recommends npm libgl1 libglib2.0-0 ca-certificates \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY server ./server
COPY sim ./sim
COPY web ./web
COPY configs ./configs
RUN pip install -e . && tar-gcs models install && tar-gcs models verify

EXPOSE 8000 8081 14540/udp
# Inside the container the published ports decide who can reach it; the vehicle sends from outside, so
# MAVLink listens on every container interface (the built-in default is loopback only). The viser view
# stays on loopback (it has no token): port 8081 is reachable only from inside the container.
ENV TAR_GCS_CONNECTION__MAVLINK_URL=udpin://0.0.0.0:14540
CMD ["tar-gcs", "serve", "--host", "0.0.0.0", "--config", "configs/default.yaml"]
