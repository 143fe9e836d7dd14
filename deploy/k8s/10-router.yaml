# The Zenoh router: a ConfigMap holding deploy/zenoh-router.json5 (an exact copy; a test
# checks it), a one-replica Deployment running zenohd from the official image, and the
# Service every other pod connects to as tcp/gpp-router:7447.
apiVersion: v1
kind: ConfigMap
metadata:
  name: gpp-router-config
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: router
data:
  router.json5: |
    // Standalone Zenoh router for a gpp-fleet run spread over several machines or containers.
    //
    // Used by deploy/docker-compose.yml (mounted into the eclipse/zenoh image and passed to
    // zenohd with -c) and, as a copy in a ConfigMap, by deploy/k8s/10-router.yaml; a test
    // (tests/test_deploy.py) checks that the two copies are identical and that this file opens
    // a real router with the Zenoh version the project pins.
    //
    // On one machine you do not need this file: `gpp up` and a bare `gpp learner` embed a
    // router in the learner process. Keys are quoted so that the file is also plain JSON once
    // the comments and trailing commas are stripped.
    {
      // A router forwards between clients (the learner, the actors, the console); the
      // processes themselves run in client mode and only ever talk to it.
      "mode": "router",

      // Listen on every interface, IPv6 and IPv4 (a dual-stack socket on Linux), on Zenoh's
      // default port 7447, which is also the port every `--connect tcp/HOST:7447` in deploy/
      // uses. Where IPv6 is disabled in the kernel (some Kubernetes nodes), use
      // "tcp/0.0.0.0:7447" instead.
      "listen": {
        "endpoints": ["tcp/[::]:7447"],
      },

      // A standalone router connects to nothing. To join two sites, list the other site's
      // router here (e.g. "tcp/router.site-b.example:7447") and the two routers will mesh.
      "connect": {
        "endpoints": [],
      },

      // Multicast scouting off: Docker bridges and most cloud networks drop UDP multicast
      // anyway, and on a shared LAN it would let a stray Zenoh process on the default port
      // join this run's key space. Every process names the router explicitly with --connect.
      // Gossip stays on (Zenoh's default) so that clients learn about each other through the
      // router.
      "scouting": {
        "multicast": {
          "enabled": false,
        },
      },

      // Transitions are published reliably with blocking congestion control so that none is
      // ever dropped (Zenoh's default, DROP, lost 44% of a 200k-message burst when measured).
      // Blocking means a slow learner back-pressures the router; Zenoh closes a link that has
      // been blocked for wait_before_close microseconds (default 5 s). A learner writing a
      // large checkpoint can stall longer than that, so allow 60 s before giving up on it.
      "transport": {
        "link": {
          "tx": {
            "queue": {
              "congestion_control": {
                "block": {
                  "wait_before_close": 60000000,
                },
              },
            },
          },
        },
      },

      // Read-only admin space, so that `z_get -s '@/**'` (or any Zenoh client) can list the
      // sessions connected to this router when debugging who has joined; nothing can write.
      "adminspace": {
        "enabled": true,
        "permissions": {
          "read": true,
          "write": false,
        },
      },

      // No plugins: the fleet needs only routing. The REST plugin, if your zenohd image ships
      // it, can be enabled with "rest": { "http_port": 8000 } for curl-able access to the keys.
      "plugins": {},
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gpp-router
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: router
spec:
  # One router: the learner, actors and console all meet there. More routers would need
  # to be meshed (connect.endpoints in the json5), which this deployment does not need.
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/part-of: gpp-fleet
      app.kubernetes.io/component: router
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: gpp-fleet
        app.kubernetes.io/component: router
    spec:
      containers:
        - name: zenohd
          # Keep in step with the eclipse-zenoh Python package (pyproject.toml pins 1.x).
          image: eclipse/zenoh:1.10.2
          args: ["-c", "/etc/zenoh/router.json5"]
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          volumeMounts:
            - name: config
              mountPath: /etc/zenoh
              readOnly: true
          # zenohd accepts TCP connections as soon as it listens; a restarted router is
          # rejoined by the clients on their own (about 3 s when measured).
          readinessProbe:
            tcpSocket:
              port: zenoh
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: zenoh
            initialDelaySeconds: 10
            periodSeconds: 10
          resources:
            requests:
              cpu: 250m
              memory: 64Mi
      volumes:
        - name: config
          configMap:
            name: gpp-router-config
---
apiVersion: v1
kind: Service
metadata:
  name: gpp-router
  namespace: gpp-fleet
  labels:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: router
spec:
  # ClusterIP: reachable inside the cluster only. To let actors outside the cluster join,
  # change the type to LoadBalancer (or NodePort) and open 7447/tcp to them.
  type: ClusterIP
  selector:
    app.kubernetes.io/part-of: gpp-fleet
    app.kubernetes.io/component: router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
