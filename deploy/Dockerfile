# syntax=docker/dockerfile:1
# aft-handover images, one per side of the split (build context: the repository root):
#   docker build -f deploy/Dockerfile --target onboard  -t aft-handover:onboard  .
#   docker build -f deploy/Dockerfile --target offboard -t aft-handover:offboard .
# onboard : robot-bridge and the router; the kernel + py_trees only (no torch, no open3d: the
#           build fails if either got in).
# offboard: perception, llm-reasoner, transfer, grasp-planner (all role extras; torch from
#           TORCH_INDEX, CPU wheels by default; pass the CUDA index for a GPU server).
# The zenoh configs are in /app/deploy; certificates are mounted at /etc/aft-handover/certs.

ARG PYTHON_VERSION=3.11

# ---- common runtime base -----------------------------------------------------------------------
FROM python:${PYTHON_VERSION}-slim-bookworm AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH \
    AFT_MODE=client \
    AFT_LOG_LEVEL=INFO
RUN useradd --system --uid 10001 --create-home --home-dir /home/aft aft
WORKDIR /app

# ---- the source, once ---------------------------------------------------------------------------
FROM base AS source
COPY pyproject.toml README.md /src/
COPY shared /src/shared
COPY services /src/services
COPY database /src/database
COPY cli /src/cli

# ---- build stages: one venv per side ------------------------------------------------------------
FROM source AS build-onboard
RUN python -m venv /opt/venv && pip install "/src[onboard]"
RUN python -c "import importlib.util as u; bad = [m for m in ('torch', 'open3d') if u.find_spec(m)]; \
assert not bad, f'onboard image must not carry {bad}'"

FROM source AS build-offboard
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN python -m venv /opt/venv \
 && pip install --extra-index-url "${TORCH_INDEX}" "/src[perception,reasoner,transfer,planner,database]"

# ---- runtime images -----------------------------------------------------------------------------
FROM base AS onboard
COPY --from=build-onboard /opt/venv /opt/venv
COPY deploy/*.json5 /app/deploy/
ENV AFT_ZENOH_CONFIG=/app/deploy/onboard-tls.json5
USER aft
CMD ["python", "-m", "services.robot_bridge"]

FROM base AS offboard
# open3d needs libusb and libgomp at import time (see the platform notes)
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build-offboard /opt/venv /opt/venv
COPY deploy/*.json5 /app/deploy/
ENV AFT_ZENOH_CONFIG=/app/deploy/offboard-tls.json5 \
    MPLBACKEND=Agg
USER aft
CMD ["python", "-m", "services.transfer"]
