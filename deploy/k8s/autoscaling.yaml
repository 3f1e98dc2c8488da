# Autoscaling for ovsg on Kubernetes, with KEDA (https://keda.sh, 2.12 or newer; install it first).
#   kubectl apply -f deploy/k8s/ovsg.yaml -f deploy/k8s/autoscaling.yaml
# KEDA creates and drives the HPAs; remove `replicas:` drift by letting it own the Deployments.
# docs/deploy.md explains each signal, threshold and what happens on scale-in.
#
# Ingestion: one worker per unfinished scene. Workers XDEL a job when its scene is ready or failed,
# so the stream's length is exactly the scenes waiting plus the scenes being built. A worker that is
# scaled in hands its scene back at the next progress report (seconds), another worker takes it.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata: { name: ingestion }
spec:
  scaleTargetRef: { name: ingestion }
  minReplicaCount: 1
  maxReplicaCount: 16
  pollingInterval: 10
  cooldownPeriod: 120     # seconds without work before going back to minReplicaCount
  triggers:
    - type: redis-streams
      metadata:
        address: redis:6379
        stream: "ovsg:jobs"
        consumerGroup: ingestion
        streamLength: "1"          # target: one unfinished scene per worker
---
# Encoders: scale on the rows waiting in the replicas' batch queues (ovsg_encoder_queue_depth,
# scraped by Prometheus from the metrics port 9101). 256 rows = 4 full forward passes (max batch 64)
# waiting per replica: callers start to queue behind more than the batch in flight. Lower it for slow
# accelerators (crops/s per GPU: bench/gpu.sh). New replicas get traffic within
# grpc_max_connection_age_s (20 s): servers close connections, clients re-resolve the headless
# Service and balance round robin over every pod.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata: { name: encoder }
spec:
  scaleTargetRef: { name: encoder }
  minReplicaCount: 1
  maxReplicaCount: 8
  pollingInterval: 15
  cooldownPeriod: 300     # GPU pods are slow to start (model load): keep them a while
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleDown:
          stabilizationWindowSeconds: 300
          policies: [{ type: Pods, value: 1, periodSeconds: 120 }]
  triggers:
    - type: prometheus
      metadata:
        serverAddress: http://prometheus.monitoring.svc:9090
        query: sum(ovsg_encoder_queue_depth{kind="image"})
        threshold: "256"            # waiting rows per replica
        activationThreshold: "1"
