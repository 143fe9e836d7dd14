# Everything of one gpp-fleet deployment lives in its own namespace, so that
# `kubectl delete namespace gpp-fleet` removes it (checkpoint volumes included).
apiVersion: v1
kind: Namespace
metadata:
  name: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
