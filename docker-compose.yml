# The distributed mode on one box. The same commands run as processes in
# tests/e2e/test_distributed.py; keep the two in step.
#   docker compose up --build
#   docker compose up --scale encoder=3      # three GPU encoder replicas behind one DNS name
# Encoders are reached as dns:///encoder:50051: Docker's DNS answers with every replica's address
# and the gRPC clients balance round robin over them (no load balancer needed).
# Each role runs its own slim image, built from one Dockerfile (deploy/Dockerfile, --target).
# Only query publishes ports; encoder, selection and Redis are reachable inside the compose network
# alone, and the gRPC services require the service token:
#   export OVSG_INTERNAL_TOKEN=$(openssl rand -hex 32) OVSG_API_KEYS=tenant:key,...
x-ovsg: &ovsg
  environment: &env
    OVSG_INTERNAL_TOKEN: ${OVSG_INTERNAL_TOKEN:?set OVSG_INTERNAL_TOKEN to a long random string}
    OVSG_API_KEYS: ${OVSG_API_KEYS:-}
    OVSG_REDIS_URL: redis://redis:6379/0
    OVSG_ENCODER_ADDR: dns:///encoder:50051
    OVSG_SELECTION_ADDR: selection:50052
    OVSG_MODEL: ${OVSG_MODEL:-ViT-B-32:laion2b_s34b_b79k}
    OVSG_DATA_DIR: /data
    OVSG_HOST: 0.0.0.0   # servers bind every interface inside their container
  volumes:
    - data:/data        # uploads, shared by query (writes) and ingestion (reads)
    - models:/models    # Hugging Face cache with the CLIP weights (or bake them into the image)
  restart: unless-stopped

services:
  redis:
    image: redis:7
    # Durable: every write in the append-only file, fsync'ed every second, on a named volume
    # (a restart, even a kill, loses at most the last second; tests/e2e/test_self_healing.py).
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
    volumes:
      - redis:/data
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  encoder:
    <<: *ovsg
    image: ovsg-encoder:latest
    build: { context: ., dockerfile: deploy/Dockerfile, target: encoder }
    stop_grace_period: 45s   # drain: calls in flight get drain_grace_s (30 s)
    depends_on:
      redis: { condition: service_healthy }
    # Text embeddings are cached in-process and shared across replicas in Redis.
    command: ["encoder", "--port", "50051", "--metrics-port", "9101", "--text-cache-shared"]
    healthcheck:
      test: ["CMD", "ovsg", "health", "127.0.0.1:50051"]
      interval: 10s
      start_period: 120s   # model load
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  selection:
    <<: *ovsg
    image: ovsg-query:latest   # the query image runs selection too (neither needs torch)
    build: { context: ., dockerfile: deploy/Dockerfile, target: query }
    command: ["selection", "--port", "50052"]
    depends_on:
      redis: { condition: service_healthy }
      encoder: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ovsg", "health", "127.0.0.1:50052"]
      interval: 10s

  ingestion:
    <<: *ovsg
    image: ovsg-ingestion:latest
    build: { context: ., dockerfile: deploy/Dockerfile, target: ingestion }
    stop_grace_period: 45s   # a stopped worker hands its scene back to the others first
    command: ["ingestion", "--health-port", "9100"]
    depends_on:
      redis: { condition: service_healthy }
      encoder: { condition: service_healthy }
      selection: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ovsg", "health", "http://127.0.0.1:9100/healthz"]
      interval: 10s

  query:
    <<: *ovsg
    image: ovsg-query:latest
    build: { context: ., dockerfile: deploy/Dockerfile, target: query }
    command: ["query", "--port", "8000", "--grpc-port", "50053"]
    ports:
      - "8000:8000"
      - "50053:50053"
    depends_on:
      redis: { condition: service_healthy }
      encoder: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "ovsg", "health", "http://127.0.0.1:8000/healthz"]
      interval: 10s

volumes:
  data:
  models:
  redis:
