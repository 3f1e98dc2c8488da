# ovsg on Kubernetes: encoders as a GPU Deployment behind a headless Service (clients resolve every
# pod and balance round robin), ingestion workers scaled on stream lag, query stateless.
# kubectl apply -f deploy/k8s/secrets.example.yaml   # edit first: the service token and the API keys
# kubectl apply -f deploy/k8s/ovsg.yaml [-f deploy/k8s/autoscaling.yaml]
# Images: one per role from deploy/Dockerfile (--target query|ingestion|encoder), see docs/deploy.md.
# Only query is reachable from outside the namespace (NetworkPolicy below); the internal gRPC
# services also require OVSG_INTERNAL_TOKEN. Requests and limits come from measured peaks
# (docs/deploy.md); every ovsg pod runs as the image's non-root user ovsg (uid 10001).
apiVersion: v1
kind: ConfigMap
metadata: { name: ovsg-config }
data:
  OVSG_REDIS_URL: redis://redis:6379/0
  OVSG_ENCODER_ADDR: dns:///encoder:50051
  OVSG_SELECTION_ADDR: dns:///selection:50052
  OVSG_MODEL: ViT-H-14:laion2b_s32b_b79k
  OVSG_DATA_DIR: /data
  OVSG_HOST: 0.0.0.0
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata: { name: ovsg-data }
spec:
  # Uploads (query writes, ingestion reads) and the bulky artifacts (blobs/: point clouds, features,
  # thumbnails, written by ingestion and selection, read by query).
  accessModes: [ReadWriteMany]
  resources: { requests: { storage: 100Gi } }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata: { name: redis-data }
spec:
  accessModes: [ReadWriteOnce]
  resources: { requests: { storage: 20Gi } }
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: redis }
spec:
  replicas: 1
  strategy: { type: Recreate }   # one pod at a time on the ReadWriteOnce volume
  selector: { matchLabels: { app: redis } }
  template:
    metadata: { labels: { app: redis } }
    spec:
      containers:
        - name: redis
          image: redis:7
          # Durable: the append-only file, fsync'ed every second, on a persistent volume; a restart
          # (even a kill) loses at most the last second (tests/e2e/test_self_healing.py).
          args: ["--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
          ports: [{ containerPort: 6379 }]
          volumeMounts: [{ name: redis-data, mountPath: /data }]
          resources:
            requests: { cpu: 250m, memory: 512Mi }
            limits: { memory: 4Gi }
          startupProbe: { exec: { command: [redis-cli, ping] }, periodSeconds: 2, failureThreshold: 150 }
          readinessProbe: { exec: { command: [redis-cli, ping] }, periodSeconds: 5 }
      volumes: [{ name: redis-data, persistentVolumeClaim: { claimName: redis-data } }]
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
    metadata: { labels: { app: encoder, part-of: ovsg } }
    spec:
      # On SIGTERM health turns NOT_SERVING, new calls go elsewhere, calls in flight get 30 s.
      terminationGracePeriodSeconds: 45
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: encoder
          image: ovsg-encoder:latest
          args: ["encoder", "--port", "50051", "--metrics-port", "9101", "--text-cache-shared"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          env:
            - name: OVSG_INTERNAL_TOKEN
              valueFrom: { secretKeyRef: { name: ovsg-secrets, key: internal-token } }
          ports: [{ containerPort: 50051 }, { containerPort: 9101, name: metrics }]
          securityContext: { allowPrivilegeEscalation: false }
          resources:
            requests: { cpu: "2", memory: 6Gi }
            limits: { memory: 16Gi, nvidia.com/gpu: 1 }
          # Loading ViT-H takes minutes on a cold node: up to 10 min to start, then the liveness
          # probe takes over (no fixed initial delay).
          startupProbe: { grpc: { port: 50051 }, periodSeconds: 5, failureThreshold: 120 }
          readinessProbe: { grpc: { port: 50051 }, periodSeconds: 5 }
          livenessProbe: { grpc: { port: 50051 }, periodSeconds: 10 }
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
  # Each scene's calls go to the replica it hashes to (clients resolve the headless Service); a
  # replica that restarts loses its scenes and ingestion sends their views again.
  replicas: 2
  selector: { matchLabels: { app: selection } }
  template:
    metadata: { labels: { app: selection, part-of: ovsg } }
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: selection
          image: ovsg-query:latest
          args: ["selection", "--port", "50052"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          env:
            - name: OVSG_INTERNAL_TOKEN
              valueFrom: { secretKeyRef: { name: ovsg-secrets, key: internal-token } }
          ports: [{ containerPort: 50052 }]
          volumeMounts: [{ name: data, mountPath: /data }]   # it writes each scene's features there
          securityContext: { allowPrivilegeEscalation: false }
          resources:
            requests: { cpu: 500m, memory: 256Mi }
            limits: { memory: 2Gi }
          startupProbe: { grpc: { port: 50052 }, periodSeconds: 2, failureThreshold: 60 }
          readinessProbe: { grpc: { port: 50052 }, periodSeconds: 5 }
          livenessProbe: { grpc: { port: 50052 }, periodSeconds: 10 }
      volumes: [{ name: data, persistentVolumeClaim: { claimName: ovsg-data } }]
---
apiVersion: v1
kind: Service
metadata: { name: selection }
spec:
  clusterIP: None   # headless, as the encoders', for clients that resolve every replica
  selector: { app: selection }
  ports: [{ port: 50052, name: grpc }]
---
apiVersion: apps/v1
kind: Deployment
metadata: { name: ingestion }
spec:
  replicas: 2   # deploy/k8s/autoscaling.yaml scales it on the ovsg:jobs stream (KEDA)
  selector: { matchLabels: { app: ingestion } }
  template:
    metadata: { labels: { app: ingestion, part-of: ovsg } }
    spec:
      # On SIGTERM a worker hands its scene back within drain_grace_s (30 s), then exits.
      terminationGracePeriodSeconds: 45
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: ingestion
          image: ovsg-ingestion:latest
          args: ["ingestion", "--health-port", "9100"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          env:
            - name: OVSG_INTERNAL_TOKEN
              valueFrom: { secretKeyRef: { name: ovsg-secrets, key: internal-token } }
          volumeMounts: [{ name: data, mountPath: /data }]
          securityContext: { allowPrivilegeEscalation: false }
          resources:
            requests: { cpu: "2", memory: 2Gi }
            limits: { memory: 8Gi }
          # /healthz: the worker thread is alive and Redis answers.
          startupProbe: { httpGet: { path: /healthz, port: 9100 }, periodSeconds: 2, failureThreshold: 90 }
          readinessProbe: { httpGet: { path: /healthz, port: 9100 }, periodSeconds: 5 }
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
    metadata: { labels: { app: query, part-of: ovsg } }
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: query
          image: ovsg-query:latest
          args: ["query", "--port", "8000", "--grpc-port", "50053"]
          envFrom: [{ configMapRef: { name: ovsg-config } }]
          env:
            - name: OVSG_INTERNAL_TOKEN
              valueFrom: { secretKeyRef: { name: ovsg-secrets, key: internal-token } }
            - { name: OVSG_API_KEYS_FILE, value: /etc/ovsg/api-keys }
            - { name: OVSG_PUBLIC_DOCS, value: "false" }
          ports: [{ containerPort: 8000 }, { containerPort: 50053 }]
          volumeMounts:
            - { name: data, mountPath: /data }
            - { name: api-keys, mountPath: /etc/ovsg, readOnly: true }
          securityContext: { allowPrivilegeEscalation: false }
          resources:
            requests: { cpu: "1", memory: 1Gi }
            limits: { memory: 6Gi }   # the cross-scene index: ~2 GB per 1 M objects per worker
          startupProbe: { httpGet: { path: /healthz, port: 8000 }, periodSeconds: 2, failureThreshold: 60 }
          readinessProbe: { httpGet: { path: /readyz, port: 8000 }, periodSeconds: 5 }
          livenessProbe: { httpGet: { path: /healthz, port: 8000 }, periodSeconds: 10 }
      volumes:
        - { name: data, persistentVolumeClaim: { claimName: ovsg-data } }
        - name: api-keys
          secret: { secretName: ovsg-secrets, items: [{ key: api-keys, path: api-keys }] }
---
apiVersion: v1
kind: Service
metadata: { name: query }
spec: { selector: { app: query }, ports: [{ port: 80, targetPort: 8000, name: http }, { port: 50053, name: grpc }] }
---
# Network: nothing reaches a pod of this namespace unless a policy below lets it. Only query takes
# traffic from anywhere; encoder, selection and Redis only from the ovsg pods that call them.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata: { name: default-deny-ingress }
spec:
  podSelector: {}
  policyTypes: [Ingress]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata: { name: query-from-anywhere }
spec:
  podSelector: { matchLabels: { app: query } }
  policyTypes: [Ingress]
  ingress:
    - ports: [{ port: 8000 }, { port: 50053 }]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata: { name: encoder-from-ovsg }
spec:
  podSelector: { matchLabels: { app: encoder } }
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector: { matchLabels: { app: query } }
        - podSelector: { matchLabels: { app: ingestion } }
        - podSelector: { matchLabels: { app: selection } }
      ports: [{ port: 50051 }]
    - from: [{ podSelector: {} }]   # Prometheus and KEDA in this namespace scrape the metrics port
      ports: [{ port: 9101 }]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata: { name: selection-from-ingestion }
spec:
  podSelector: { matchLabels: { app: selection } }
  policyTypes: [Ingress]
  ingress:
    - from: [{ podSelector: { matchLabels: { app: ingestion } } }]
      ports: [{ port: 50052 }]
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata: { name: redis-from-ovsg }
spec:
  podSelector: { matchLabels: { app: redis } }
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector: { matchLabels: { part-of: ovsg } }
        # KEDA's redis-streams scaler (autoscaling.yaml) reads the job stream from its namespace.
        - namespaceSelector: { matchLabels: { kubernetes.io/metadata.name: keda } }
      ports: [{ port: 6379 }]
