# ovsg on Kubernetes: encoders as a GPU Deployment behind a headless Service (clients resolve every
# pod and balance round robin), ingestion workers scaled on stream lag, query stateless.
# kubectl apply -f deploy/k8s/ovsg.yaml [-f deploy/k8s/autoscaling.yaml]
# Images: one per role from deploy/Dockerfile (--target query|ingestion|encoder), see docs/deploy.md.
apiVersion: v1
kind: ConfigMap
metadata: { name: ovsg-config }
data:
  OVSG_REDIS_URL: redis://redis:6379/0
  OVSG_ENCODER_ADDR: dns:///encoder:50051
  OVSG_SELECTION_ADDR: selection:50052
  OVSG_MODEL: ViT-H-14:laion2b_s32b_b79k
  OVSG_DATA_DIR: /data
  OVSG_HOST: 0.0.0.0
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata: { name: ovsg-data }
spec:
  accessModes: [ReadWriteMany]   # query writes uploads, ingestion reads them
  resources: { requests: { storage: 100Gi } }
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: redis }
spec:
  replicas: 1
  selector: { matchLabels: { app: redis } }
  template:
    metadata: { labels: { app: redis } }
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["--save", "", "--appendonly", "no"]
          ports: [{ containerPort: 6379 }]
---
apiVersion: v1
kind: Service
metadata: { name: redis }
spec: { selector: { app: redis }, ports: [{ port: 6379 }] }
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: encoder }
spec:
  replicas: 2
  selector: { matchLabels: { app: encoder } }
  template:
    metadata: { labels: { app: encoder } }
    spec:
      # On SIGTERM health turns NOT_SERVING, new calls go elsewhere, calls in flight get 30 s.
      terminationGracePeriodSeconds: 45
      containers:
        - name: encoder
          image: ovsg-encoder:latest
          args: ["encoder", "--port", "50051", "--metrics-port", "9101", "--text-cache-shared"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          ports: [{ containerPort: 50051 }, { containerPort: 9101, name: metrics }]
          resources: { limits: { nvidia.com/gpu: 1 } }
          readinessProbe: { grpc: { port: 50051 }, periodSeconds: 5 }
          livenessProbe: { grpc: { port: 50051 }, initialDelaySeconds: 120, periodSeconds: 10 }
---
apiVersion: v1
kind: Service
metadata: { name: encoder }
spec:
  clusterIP: None   # headless: DNS returns every ready pod, gRPC balances round robin
  selector: { app: encoder }
  ports: [{ port: 50051, name: grpc }]
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: selection }
spec:
  replicas: 1   # holds per-scene selection state in memory (O(objects)); see docs/architecture.md
  selector: { matchLabels: { app: selection } }
  template:
    metadata: { labels: { app: selection } }
    spec:
      containers:
        - name: selection
          image: ovsg-query:latest
          args: ["selection", "--port", "50052"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          ports: [{ containerPort: 50052 }]
          readinessProbe: { grpc: { port: 50052 }, periodSeconds: 5 }
---
apiVersion: v1
kind: Service
metadata: { name: selection }
spec: { selector: { app: selection }, ports: [{ port: 50052, name: grpc }] }
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: ingestion }
spec:
  replicas: 2   # deploy/k8s/autoscaling.yaml scales it on the ovsg:jobs stream (KEDA)
  selector: { matchLabels: { app: ingestion } }
  template:
    metadata: { labels: { app: ingestion } }
    spec:
      # On SIGTERM a worker hands its scene back within drain_grace_s (30 s), then exits.
      terminationGracePeriodSeconds: 45
      containers:
        - name: ingestion
          image: ovsg-ingestion:latest
          args: ["ingestion", "--health-port", "9100"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          volumeMounts: [{ name: data, mountPath: /data }]
          livenessProbe: { httpGet: { path: /healthz, port: 9100 }, periodSeconds: 10 }
      volumes: [{ name: data, persistentVolumeClaim: { claimName: ovsg-data } }]
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: query }
spec:
  replicas: 2
  selector: { matchLabels: { app: query } }
  template:
    metadata: { labels: { app: query } }
    spec:
      containers:
        - name: query
          image: ovsg-query:latest
          args: ["query", "--port", "8000", "--grpc-port", "50053"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          ports: [{ containerPort: 8000 }, { containerPort: 50053 }]
          volumeMounts: [{ name: data, mountPath: /data }]
          readinessProbe: { httpGet: { path: /readyz, port: 8000 }, periodSeconds: 5 }
          livenessProbe: { httpGet: { path: /healthz, port: 8000 }, periodSeconds: 10 }
      volumes: [{ name: data, persistentVolumeClaim: { claimName: ovsg-data } }]
---
apiVersion: v1
kind: Service
metadata: { name: query }
spec: { selector: { app: query }, ports: [{ port: 80, targetPort: 8000, name: http }, { port: 50053, name: grpc }] }
