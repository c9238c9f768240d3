# CPU worker image: runs `tasrp worker` against a shared database.
#
# Build from the repository root (BuildKit reads docker/cpu.Dockerfile.dockerignore):
#   docker build -f docker/cpu.Dockerfile -t tasrp-worker:cpu \
#     --build-arg TASRP_GIT_COMMIT="$(git rev-parse HEAD)" \
#     --build-arg TASRP_GIT_DIRTY="$(test -z "$(git status --porcelain -- tasrp pyproject.toml)" && echo 0 || echo 1)" .
# Start (PostgreSQL; the password comes from a mounted ~/.pgpass, not the URL):
#   docker run -d --name tasrp-cpu-1 \
#     -e TASRP_DB=postgresql+psycopg://tasrp@db-host:5432/tasrp \
#     -v "$HOME/.pgpass:/root/.pgpass:ro" -v /shared/checkpoints:/data/checkpoints \
#     tasrp-worker:cpu --experiment paper-main
FROM python:3.11-slim

ARG TASRP_GIT_COMMIT=""
ARG TASRP_GIT_DIRTY=""
ENV TASRP_GIT_COMMIT=${TASRP_GIT_COMMIT} \
    TASRP_GIT_DIRTY=${TASRP_GIT_DIRTY} \
    TASRP_CHECKPOINTS=/data/checkpoints \
    JAX_PLATFORMS=cpu \
    PYTHONUNBUFFERED=1

WORKDIR /opt/tasrp
COPY pyproject.toml README.md ./
COPY tasrp ./tasrp
RUN pip install --no-cache-dir ".[postgres]"

WORKDIR /data
ENTRYPOINT ["tasrp", "worker"]
CMD ["--wait"]
