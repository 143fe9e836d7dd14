# The rollout actors: a Deployment whose replica count is the fleet size
# (`kubectl -n gpp-fleet scale deployment/gpp-actor --replicas=8`). Actors are stateless:
# a new or restarted one asks the learner's queryable for the newest snapshot and starts.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gpp-actor
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/part-of: gpp-fleet
      app.kubernetes.io/component: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: gpp-fleet
        app.kubernetes.io/component: actor
    spec:
      # Actors flush the transitions they hold on SIGTERM before exiting.
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsUser: 10001
        runAsNonRoot: true
        fsGroup: 10001  # group-readable secret files
      containers:
        - name: actor
          image: gpp-fleet:latest
          imagePullPolicy: IfNotPresent
          # Pods of a Deployment have no index, so the actor id is the CRC-32 of the pod
          # name (the hostname, unique per pod) as a decimal number, and also its seed so
          # that pods simulate different episodes; `kubectl logs` tells which pod is which.
          # $$ is Kubernetes' escape for a literal $ (it would otherwise try to expand
          # $(...) as a variable reference).
          command:
            - /bin/sh
            - -c
            - id=$$(hostname | cksum | cut -d' ' -f1); exec gpp actor --id "$id" --seed "$id" "$@"
            - gpp-actor
          args:
            - --run
            - fleet
            - --connect
            - tls/gpp-router:7447
            - --tls-ca
            - /run/secrets/gpp-tls-ca
            - --credentials
            - /run/secrets/gpp-actor
            - --batch
            - "64"
          resources:
            requests:
              # One core per actor: rollouts are CPU-bound numpy work.
              cpu: "1"
              memory: 512Mi
          volumeMounts:
            - name: secrets
              mountPath: /run/secrets
              readOnly: true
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
                    - {key: actor.json, path: gpp-actor}
              - secret:
                  name: gpp-tls
                  items:
                    - {key: ca.pem, path: gpp-tls-ca}
