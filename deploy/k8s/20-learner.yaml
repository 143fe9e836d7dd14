# The central learner: a StatefulSet of exactly one pod, so that its checkpoint volume
# (volumeClaimTemplates) follows it across restarts and reschedules, and --resume picks
# the Q-tables up where they were. It is a Zenoh client of the gpp-router Service.
apiVersion: v1
kind: Service
metadata:
  # The StatefulSet's governing Service (required by serviceName). Headless and without
  # ports: nothing connects to the learner directly, everything goes through the router.
  name: gpp-learner
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: learner
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: gpp-learner
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: learner
spec:
  serviceName: gpp-learner
  # One learner per run: it owns the Q-tables; two would fight over the policy key.
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/part-of: gpp-fleet
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: gpp-fleet
        app.kubernetes.io/component: learner
    spec:
      # The learner writes a final checkpoint on SIGTERM; give it time before SIGKILL.
      terminationGracePeriodSeconds: 60
      securityContext:
        # The image runs as uid 10001 (deploy/Dockerfile); fsGroup makes the fresh
        # persistent volume writable by it.
        runAsUser: 10001
        runAsNonRoot: true
        fsGroup: 10001
      containers:
        - name: learner
          # Build with deploy/Dockerfile and push to a registry your nodes can pull from,
          # then set the image here (or `kubectl set image`).
          image: gpp-fleet:latest
          imagePullPolicy: IfNotPresent
          args:
            - learner
            - --run
            - fleet
            - --connect
            - tls/gpp-router:7447
            - --tls-ca
            - /run/secrets/gpp-tls-ca
            - --credentials
            - /run/secrets/gpp-learner
            - --checkpoint-dir
            - /checkpoints
            - --resume
          volumeMounts:
            - name: checkpoints
              mountPath: /checkpoints
            - name: secrets
              mountPath: /run/secrets
              readOnly: true
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
      volumes:
        # Only this identity's login and the CA (Secrets from deploy/README.md, "Secrets");
        # 0440 with the pod's fsGroup so that uid 10001 can read them and nobody else.
        - name: secrets
          projected:
            defaultMode: 0440
            sources:
              - secret:
                  name: gpp-access
                  items:
                    - {key: learner.json, path: gpp-learner}
              - secret:
                  name: gpp-tls
                  items:
                    - {key: ca.pem, path: gpp-tls-ca}
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
        labels:
          app.kubernetes.io/part-of: gpp-fleet
          app.kubernetes.io/component: learner
      spec:
        accessModes: ["ReadWriteOnce"]
        # The cluster's default StorageClass; set storageClassName to choose another.
        resources:
          requests:
            storage: 1Gi
