# The secrets ovsg.yaml reads. Do not apply this file as it is: make your own, e.g.
#   kubectl create secret generic ovsg-secrets \
#     --from-literal=internal-token="$(openssl rand -hex 32)" --from-file=api-keys=./api-keys
# api-keys: one entry per line, tenant:key (a bare key belongs to the tenant "default"), '#' comments.
apiVersion: v1
kind: Secret
metadata: { name: ovsg-secrets }
type: Opaque
stringData:
  internal-token: REPLACE-WITH-A-LONG-RANDOM-STRING
  api-keys: |
    # tenant:key, one per line
    lab-a:REPLACE-WITH-A-KEY
