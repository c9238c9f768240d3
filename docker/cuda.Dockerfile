# CUDA worker image: `tasrp worker` on one NVIDIA GPU, jax from the jax[cuda12] wheels
# (they bundle CUDA and cuDNN; the host needs only the NVIDIA driver and the NVIDIA
# Container Toolkit).
#
# Build from the repository root (BuildKit reads docker/cuda.Dockerfile.dockerignore):
#   docker build -f docker/cuda.Dockerfile -t tasrp-worker:cuda \
#     --build-arg TASRP_GIT_COMMIT="$(git rev-parse HEAD)" \
#     --build-arg TASRP_GIT_DIRTY="$(test -z "$(git status --porcelain -- tasrp pyproject.toml)" && echo 0 || echo 1)" .
# Start one container per GPU:
#   for gpu in 0 1; do
#     docker run -d --name tasrp-gpu-$gpu --gpus "device=$gpu" \
#       -e TASRP_DB=postgresql+psycopg://tasrp@db-host:5432/tasrp \
#       -v "$HOME/.pgpass:/root/.pgpass:ro" -v /shared/checkpoints:/data/checkpoints \
#       tasrp-worker:cuda --experiment paper-main
#   done
FROM python:3.12-slim

ARG TASRP_GIT_COMMIT=""
ARG TASRP_GIT_DIRTY=""
ENV TASRP_GIT_COMMIT=${TASRP_GIT_COMMIT} \
    TASRP_GIT_DIRTY=${TASRP_GIT_DIRTY} \
    TASRP_CHECKPOINTS=/data/checkpoints \
    PYTHONUNBUFFERED=1

WORKDIR /opt/tasrp
RUN pip install --no-cache-dir "jax[cuda12]>=0.10,<0.13"
COPY pyproject.toml README.md ./
COPY tasrp ./tasrp
RUN pip install --no-cache-dir ".[postgres]"

WORKDIR /data
ENTRYPOINT ["tasrp", "worker"]
CMD ["--wait"]
