# One image for every ovsg service; the command picks the service (see docker-compose.yml).
# Build: docker build -f deploy/Dockerfile -t ovsg .
# Bake CLIP weights into the image (needs network at build time):
#   docker build -f deploy/Dockerfile --build-arg BAKE_MODEL=ViT-H-14:laion2b_s32b_b79k -t ovsg:vith .
# or mount a prepared Hugging Face cache at /models (HF_HOME) instead.
FROM python:3.11-slim

RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
ENV PIP_NO_CACHE_DIR=1 HF_HOME=/models OVSG_DATA_DIR=/data PYTHONUNBUFFERED=1
# torch is pinned: the PyPI build runs on CUDA GPUs and falls back to the CPU.
RUN pip install torch==2.14.1 torchvision==0.29.1
COPY pyproject.toml README.md ./
COPY services ./services
COPY clients ./clients
RUN pip install ./clients/python ".[clip]" torch==2.14.1 torchvision==0.29.1

ARG BAKE_MODEL=""
RUN if [ -n "$BAKE_MODEL" ]; then ovsg encoder --fetch-weights --model "$BAKE_MODEL"; fi
ENV HF_HUB_OFFLINE=1

ENTRYPOINT ["ovsg"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
