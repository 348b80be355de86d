# HF-GAT on Kubernetes / k3s, with edge boards as nodes (see deploy/README.md, "Kubernetes").
#
# Nodes:   kubectl label node BASE   hfgat.io/role=base-station
#          kubectl label node BOARD  hfgat.io/role=uav-board        (each UAV board)
# Image:   the one image (deploy/Dockerfile) as localhost/hfgat:local in every node's
#          containerd, e.g. podman save localhost/hfgat:local | k3s ctr images import -
#          (arm64 boards need an arm64 build of it).
# Identities (hfgat enroll --run edge --uavs 6 --regions 2 --ledger-peers 4 --routers 1
#          --router-hosts router,router.hfgat.svc --out DIR):
#          - base-station processes: one Secret each, hfgat-id-<cn>, from DIR/<cn>/;
#          - UAVs: DIR/uav-<i>/ copied onto board i at /etc/hfgat/identity (owner 10001).
#          A StatefulSet or DaemonSet cannot mount a different Secret in each pod, and one
#          Secret with every UAV's key would hand each board all the others' private keys;
#          so each board holds its own identity, and the UAV's id is read from the CN
#          (uav-<i>) of that identity's certificate.
# The router is the Service "router" on 7447: the name that enroll's --router-hosts put in
# its certificate (tls/router:7447 from inside the namespace). Clients start through
# hfgat-wait-for (deploy/wait-for.py), which waits for the router's listener (a Zenoh
# session does not retry), then execs the role.
apiVersion: v1
kind: Namespace
metadata:
  name: hfgat
  labels:
    app.kubernetes.io/part-of: hfgat
    # every pod here meets the "restricted" Pod Security Standard except the UAVs' hostPath
    # identity (which "baseline" forbids too), so no enforce label
    pod-security.kubernetes.io/warn: restricted
---
apiVersion: v1
kind: Service
metadata:
  name: router
  namespace: hfgat
  labels:
    app.kubernetes.io/name: hfgat-router
    app.kubernetes.io/part-of: hfgat
spec:
  selector:
    app.kubernetes.io/name: hfgat-base-station
  ports:
    - name: zenoh-tls
      protocol: TCP
      port: 7447
      targetPort: zenoh-tls
---
# results: the world's in /data, each regional server's and ledger peer's in /data/<cn>
# (k3s's default local-path provisioner, on the base station's disk; ReadWriteOnce is
# enough, since every pod that mounts it runs on the base station)
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hfgat-data
  namespace: hfgat
  labels:
    app.kubernetes.io/part-of: hfgat
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 1Gi
---
# The base station: the TLS Zenoh router, the regional servers (two per region, active
# and standby) and the ledger peers, one container each, each with its own identity.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: base-station
  namespace: hfgat
  labels:
    app.kubernetes.io/name: hfgat-base-station
    app.kubernetes.io/part-of: hfgat
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: hfgat-base-station
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hfgat-base-station
        app.kubernetes.io/part-of: hfgat
    spec:
      nodeSelector:
        hfgat.io/role: base-station
      securityContext: &pod-security
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      terminationGracePeriodSeconds: 30
      containers:
        - name: router
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          args: ["router", "--listen", "tls/0.0.0.0:7447", "--identity", "/id"]
          ports:
            - name: zenoh-tls
              containerPort: 7447
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: zenoh-tls
            periodSeconds: 5
          securityContext: &container-security
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources: &small
            requests:
              cpu: 100m
              memory: 256Mi
          volumeMounts:
            - {name: id-router-0, mountPath: /id, readOnly: true}
            - {name: tmp, mountPath: /tmp}
        - name: region-0-0
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["region", "--connect", "tls/router:7447", "--identity", "/id", "--scenario", "crossing", "--duration", "30",
                 "--out", "/data/region-0-0", "--region", "0", "--index", "0"]
          securityContext: *container-security
          resources: &server
            requests:
              cpu: 250m
              memory: 512Mi
          volumeMounts:
            - {name: id-region-0-0, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: region-0-1
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["region", "--connect", "tls/router:7447", "--identity", "/id", "--scenario", "crossing", "--duration", "30",
                 "--out", "/data/region-0-1", "--region", "0", "--index", "1"]
          securityContext: *container-security
          resources: *server
          volumeMounts:
            - {name: id-region-0-1, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: region-1-0
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["region", "--connect", "tls/router:7447", "--identity", "/id", "--scenario", "crossing", "--duration", "30",
                 "--out", "/data/region-1-0", "--region", "1", "--index", "0"]
          securityContext: *container-security
          resources: *server
          volumeMounts:
            - {name: id-region-1-0, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: region-1-1
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["region", "--connect", "tls/router:7447", "--identity", "/id", "--scenario", "crossing", "--duration", "30",
                 "--out", "/data/region-1-1", "--region", "1", "--index", "1"]
          securityContext: *container-security
          resources: *server
          volumeMounts:
            - {name: id-region-1-1, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: ledger-0
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["ledger-peer", "--connect", "tls/router:7447", "--identity", "/id", "--out", "/data/ledger-0",
                 "--index", "0"]
          securityContext: *container-security
          resources: *small
          volumeMounts:
            - {name: id-ledger-0, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: ledger-1
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["ledger-peer", "--connect", "tls/router:7447", "--identity", "/id", "--out", "/data/ledger-1",
                 "--index", "1"]
          securityContext: *container-security
          resources: *small
          volumeMounts:
            - {name: id-ledger-1, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: ledger-2
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["ledger-peer", "--connect", "tls/router:7447", "--identity", "/id", "--out", "/data/ledger-2",
                 "--index", "2"]
          securityContext: *container-security
          resources: *small
          volumeMounts:
            - {name: id-ledger-2, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
        - name: ledger-3
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["ledger-peer", "--connect", "tls/router:7447", "--identity", "/id", "--out", "/data/ledger-3",
                 "--index", "3"]
          securityContext: *container-security
          resources: *small
          volumeMounts:
            - {name: id-ledger-3, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - {name: tmp, emptyDir: {medium: Memory, sizeLimit: 64Mi}}
        - {name: data, persistentVolumeClaim: {claimName: hfgat-data}}
        - {name: id-router-0, secret: {secretName: hfgat-id-router-0, defaultMode: 0440}}
        - {name: id-region-0-0, secret: {secretName: hfgat-id-region-0-0, defaultMode: 0440}}
        - {name: id-region-0-1, secret: {secretName: hfgat-id-region-0-1, defaultMode: 0440}}
        - {name: id-region-1-0, secret: {secretName: hfgat-id-region-1-0, defaultMode: 0440}}
        - {name: id-region-1-1, secret: {secretName: hfgat-id-region-1-1, defaultMode: 0440}}
        - {name: id-ledger-0, secret: {secretName: hfgat-id-ledger-0, defaultMode: 0440}}
        - {name: id-ledger-1, secret: {secretName: hfgat-id-ledger-1, defaultMode: 0440}}
        - {name: id-ledger-2, secret: {secretName: hfgat-id-ledger-2, defaultMode: 0440}}
        - {name: id-ledger-3, secret: {secretName: hfgat-id-ledger-3, defaultMode: 0440}}
---
# The world: one mission, on the base station. It starts tick 0 when the enrolled UAVs
# (6) are live, or after --wait-s with those present, and exits when the mission ends
# (which ends the UAVs and servers too). Scenario and duration: the same for every process.
apiVersion: batch/v1
kind: Job
metadata:
  name: world
  namespace: hfgat
  labels:
    app.kubernetes.io/name: hfgat-world
    app.kubernetes.io/part-of: hfgat
spec:
  backoffLimit: 0
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hfgat-world
        app.kubernetes.io/part-of: hfgat
    spec:
      restartPolicy: Never
      nodeSelector:
        hfgat.io/role: base-station
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: world
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          command: ["/usr/bin/tini", "--", "hfgat-wait-for", "router:7447", "--timeout", "120", "--", "hfgat"]
          args: ["world", "--connect", "tls/router:7447", "--identity", "/id", "--scenario", "crossing",
                 "--duration", "30", "--out", "/data", "--wait-s", "120"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
          volumeMounts:
            - {name: id, mountPath: /id, readOnly: true}
            - {name: data, mountPath: /data}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - {name: id, secret: {secretName: hfgat-id-world, defaultMode: 0440}}
        - {name: data, persistentVolumeClaim: {claimName: hfgat-data}}
        - {name: tmp, emptyDir: {medium: Memory, sizeLimit: 64Mi}}
---
# One UAV per board: every node labelled hfgat.io/role=uav-board runs one, with the
# identity provisioned on that board (see the header).
apiVersion: apps/v1
kind: DaemonSet
metadata:
  name: uav
  namespace: hfgat
  labels:
    app.kubernetes.io/name: hfgat-uav
    app.kubernetes.io/part-of: hfgat
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: hfgat-uav
  updateStrategy:
    type: RollingUpdate
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hfgat-uav
        app.kubernetes.io/part-of: hfgat
    spec:
      nodeSelector:
        hfgat.io/role: uav-board
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      terminationGracePeriodSeconds: 30
      containers:
        - name: uav
          image: localhost/hfgat:local
          imagePullPolicy: IfNotPresent
          # the id is the board identity's own (CN uav-<i>), so it cannot disagree with it
          command: ["/usr/bin/tini", "--", "/bin/sh", "-c"]
          args:
            - >-
              id=$(python -c 'from cryptography import x509;
              c = x509.load_pem_x509_certificate(open("/id/cert.pem", "rb").read());
              cn = c.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value;
              assert cn.startswith("uav-"), cn; print(int(cn[4:]))')
              && exec hfgat-wait-for router:7447 --timeout 120 -- hfgat uav --id "$id" --connect tls/router:7447 --identity /id
              --scenario crossing --duration 30
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
          volumeMounts:
            - {name: id, mountPath: /id, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: id
          hostPath:
            path: /etc/hfgat/identity
            type: Directory
        - {name: tmp, emptyDir: {medium: Memory, sizeLimit: 64Mi}}
