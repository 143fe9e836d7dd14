# The rollout actors, one Deployment of one pod per actor id, each with only its own
# login: the Secret gpp-actor-<i> holds actor<i>.json (deploy/README.md, "Secrets"). Pods
# of one Deployment share a template, so replicas could only share one identity; this
# file is made by `python -m fleet_wire.access_deploy --actors 2` (do not edit by hand;
# the router's ACL in 10-router.yaml has one subject per actor from the same command).
# Strategy Recreate: an actor's old and new pod never run at once under one id.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gpp-actor-0
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: actor
    gpp-fleet/actor: "0"
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/part-of: gpp-fleet
      app.kubernetes.io/component: actor
      gpp-fleet/actor: "0"
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: gpp-fleet
        app.kubernetes.io/component: actor
        gpp-fleet/actor: "0"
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
          args:
            - actor
            - --run
            - fleet
            - --id
            - "0"
            - --seed
            - "0"
            - --connect
            - tls/gpp-router:7447
            - --tls-ca
            - /run/secrets/gpp-tls-ca
            - --credentials
            - /run/secrets/gpp-actor
            - --batch
            - "64"
            # What no checkpoint holds yet, kept across restarts of the container (not of
            # the pod: emptyDir), re-sent by the restarted actor.
            - --spool
            - /spool
          resources:
            requests:
              # One core per actor: rollouts are CPU-bound numpy work.
              cpu: "1"
              memory: 512Mi
          volumeMounts:
            - name: secrets
              mountPath: /run/secrets
              readOnly: true
            - name: spool
              mountPath: /spool
      volumes:
        - name: spool
          emptyDir: {}
        # Only this actor's login and the CA; 0440 with the pod's fsGroup so that uid
        # 10001 can read them and nobody else.
        - name: secrets
          projected:
            defaultMode: 0440
            sources:
              - secret:
                  name: gpp-actor-0
                  items:
                    - {key: actor.json, path: gpp-actor}
              - secret:
                  name: gpp-tls
                  items:
                    - {key: ca.pem, path: gpp-tls-ca}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gpp-actor-1
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: actor
    gpp-fleet/actor: "1"
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/part-of: gpp-fleet
      app.kubernetes.io/component: actor
      gpp-fleet/actor: "1"
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: gpp-fleet
        app.kubernetes.io/component: actor
        gpp-fleet/actor: "1"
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
          args:
            - actor
            - --run
            - fleet
            - --id
            - "1"
            - --seed
            - "1"
            - --connect
            - tls/gpp-router:7447
            - --tls-ca
            - /run/secrets/gpp-tls-ca
            - --credentials
            - /run/secrets/gpp-actor
            - --batch
            - "64"
            # What no checkpoint holds yet, kept across restarts of the container (not of
            # the pod: emptyDir), re-sent by the restarted actor.
            - --spool
            - /spool
          resources:
            requests:
              # One core per actor: rollouts are CPU-bound numpy work.
              cpu: "1"
              memory: 512Mi
          volumeMounts:
            - name: secrets
              mountPath: /run/secrets
              readOnly: true
            - name: spool
              mountPath: /spool
      volumes:
        - name: spool
          emptyDir: {}
        # Only this actor's login and the CA; 0440 with the pod's fsGroup so that uid
        # 10001 can read them and nobody else.
        - name: secrets
          projected:
            defaultMode: 0440
            sources:
              - secret:
                  name: gpp-actor-1
                  items:
                    - {key: actor.json, path: gpp-actor}
              - secret:
                  name: gpp-tls
                  items:
                    - {key: ca.pem, path: gpp-tls-ca}
