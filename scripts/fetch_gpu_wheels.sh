#!/usr/bin/env bash
# Download the wheels the GPU machine lacks (SPEC §9) into .whl/ (git-ignored), for
# Python 3.12 on x86-64 Linux. The device image already has jax 0.11.2 + CUDA, flax,
# optax, numpy, pandas, matplotlib, scipy, typer, rich, pyyaml, msgpack, orbax.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
# mujoco declares pyopengl (3.2 MB) but only its EGL / OSMesa renderers import it: the env,
# training and the smoke grid ran without it (Python 3.12, jax 0.11.2, CPU, 2026-12-15),
# and the 64 MiB a device command carries is shared with the grid's state.
WHEELS=(
  brax==0.14.2 mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0
  trimesh jaxopt ml-collections tensorboardx glfw
  sqlalchemy==2.1.10 greenlet alembic mako
  pydantic==2.14.4 pydantic-core==2.50.5 annotated-types typing-inspection typing-extensions
)
mkdir -p .whl
for w in "${WHEELS[@]}"; do
  "$PY" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform any \
    -d .whl "$w"
done
"$PY" scripts/trim_wheels.py .whl  # leave out what nothing imports (test data)
ls -la .whl
du -sh .whl
