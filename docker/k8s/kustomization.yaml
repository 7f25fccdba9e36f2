# coma-dist on Kubernetes: one learner (StatefulSet), N workers (Deployment), CURVE keys from Secrets.
# docs/deploy.md ("Kubernetes") has the steps. In short, from the repository root:
#
#   coma keys docker/k8s/keys --clients k8s                   # gitignored; never commit it
#   cat docker/k8s/keys/allowed/*.key > docker/k8s/keys/allowed.keys
#   (cd docker/k8s && kustomize edit set image coma-dist=REGISTRY/coma-dist:TAG)   # or edit `images:` below
#   kubectl apply -k docker/k8s
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization

namespace: coma

resources:
  - namespace.yaml
  - serviceaccount.yaml
  - learner.yaml
  - learner-service.yaml
  - worker.yaml
  - networkpolicy.yaml

# The image every manifest names as coma-dist:0.1.0; set the registry and tag you pushed here (a tag you
# never move, or `digest:`). Never :latest.
images:
  - name: coma-dist
    newName: coma-dist
    newTag: "0.1.0"

# The CURVE keys, read from the gitignored docker/k8s/keys/ made by `coma keys` (see above). The learner
# gets its server pair and the allow-list, the workers the server public key and their client pair.
# Names get a content hash, so a new key set rolls the pods that use it.
secretGenerator:
  - name: coma-learner-keys
    files:
      - server.key_secret=keys/server.key_secret
      - allowed.keys=keys/allowed.keys
  - name: coma-worker-keys
    files:
      - server.key=keys/server.key
      - client.key_secret=keys/clients/k8s.key_secret
