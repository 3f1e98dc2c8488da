# One Dockerfile, one slim image per role (docs/deploy.md has their sizes):
#   docker build -f deploy/Dockerfile --target query     -t ovsg-query .      # also runs `selection`
#   docker build -f deploy/Dockerfile --target ingestion -t ovsg-ingestion .  # CPU torch, numba cache
#   docker build -f deploy/Dockerfile --target encoder   -t ovsg-encoder .    # CUDA torch + open_clip
#   docker build -f deploy/Dockerfile --target serve     -t ovsg .            # everything: `ovsg serve`
# Bake CLIP weights into the encoder (needs network at build time):
#   docker build -f deploy/Dockerfile --target encoder --build-arg BAKE_MODEL=ViT-H-14:laion2b_s32b_b79k .
# or mount a prepared Hugging Face cache at /models (HF_HOME) instead.
# Each target installs exactly the dependency set tests/e2e/test_roles.py starts its role from.
ARG TORCH=2.14.1
ARG TORCHVISION=0.29.1

FROM python:3.11-slim AS base
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 10001 ovsg \
    && mkdir -p /data && chown ovsg /data
WORKDIR /app
ENV PIP_NO_CACHE_DIR=1 OVSG_DATA_DIR=/data PYTHONUNBUFFERED=1 OVSG_HOST=0.0.0.0
COPY pyproject.toml README.md ./
COPY services ./services
COPY clients ./clients
ENTRYPOINT ["ovsg"]

# query and selection: no torch, no numba, no open3d.
FROM base AS query
RUN pip install .
USER ovsg
CMD ["query"]

# ingestion: the CPU build of torch (crops only) and numba with its kernels compiled at build time.
FROM base AS ingestion
ARG TORCH
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==${TORCH} \
    && pip install ".[ingestion]" torch==${TORCH}
# numba caches machine code per CPU model: a node with another CPU compiles once (~14 s) at start.
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN python -c "from ovsg.core.segmentation import warm_up; warm_up()" && chown -R ovsg /opt/numba-cache
USER ovsg
CMD ["ingestion"]

# encoder: the PyPI build of torch (CUDA; falls back to the CPU) and open_clip.
FROM base AS encoder
ARG TORCH
ARG TORCHVISION
RUN pip install torch==${TORCH} torchvision==${TORCHVISION} \
    && pip install ".[encoder]" torch==${TORCH} torchvision==${TORCHVISION}
ENV HF_HOME=/models
ARG BAKE_MODEL=""
RUN if [ -n "$BAKE_MODEL" ]; then ovsg encoder --fetch-weights --model "$BAKE_MODEL"; fi \
    && mkdir -p /models && chmod -R a+rX /models
ENV HF_HUB_OFFLINE=1
USER ovsg
CMD ["encoder"]

# serve: the embedded default, every role in one process.
FROM encoder AS serve
USER root
ARG TORCH
ARG TORCHVISION
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 \
    && rm -rf /var/lib/apt/lists/* \
    && pip install ".[all]" torch==${TORCH} torchvision==${TORCHVISION}
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN python -c "from ovsg.core.segmentation import warm_up; warm_up()" && chown -R ovsg /opt/numba-cache
USER ovsg
CMD ["serve", "--port", "8000"]
