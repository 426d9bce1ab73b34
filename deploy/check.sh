#!/usr/bin/env bash
# Checks the Kubernetes manifests: renders the kustomize base and every overlay
# (`kubectl kustomize`), validates what they render against the Kubernetes 1.37 schemas
# (`kubernetes-validate --strict`, installed from PyPI into VENV), runs every container's
# arguments through the binary's own parser (`neonav check-args`) with the ConfigMap's
# values in place of $(VAR), reads the recipe ConfigMap with `neonav recipe`, checks that
# no pod holds a token beyond its role (only the learner the full one), and makes sure that
# deliberately broken manifests fail.
#
#   deploy/check.sh                 # BIN=target/debug/neonav VENV=target/deploy-venv
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-target/debug/neonav}
VENV=${VENV:-target/deploy-venv}
K8S_VERSION=1.37
command -v kubectl > /dev/null || { echo "deploy/check.sh needs kubectl (for kustomize)" >&2; exit 1; }
[ -x "$BIN" ] || { echo "deploy/check.sh needs the neonav binary at $BIN" >&2; exit 1; }
if [ ! -x "$VENV/bin/kubernetes-validate" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet kubernetes-validate==1.37.0
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# check_rendered FILE: schemas, container arguments and the recipe of one rendering. Every
# step says `|| return 1`: `set -e` does not reach into a function called by `if`.
check_rendered() {
  "$VENV/bin/kubernetes-validate" --strict -k "$K8S_VERSION" --quiet "$1" || return 1
  "$VENV/bin/python" - "$1" "$work" > "$work/lines" <<'PY' || return 1
import json, re, sys, yaml

docs = [d for d in yaml.safe_load_all(open(sys.argv[1])) if d]
config = {}
for d in docs:
    if d["kind"] == "ConfigMap" and d["metadata"]["name"] == "neonav-config":
        config.update(d.get("data", {}))
    if d["kind"] == "ConfigMap" and "recipe.json" in d.get("data", {}):
        path = f"{sys.argv[2]}/{d['metadata']['name']}.json"
        open(path, "w").write(d["data"]["recipe.json"])
        print("recipe\t" + path)
# Which keys of the token Secret each workload's pods may hold: the full `token` only the
# learner, which checks every role's.
TOKENS = "neonav-tokens"
MAY_HOLD = {
    "learner": {"token", "worker-token", "client-token"},
    "worker": {"worker-token"},
    "evaluator": {"client-token"},
}
wrong = []
for d in docs:
    spec = d.get("spec", {}).get("template", {}).get("spec")
    if not spec:
        continue
    workload = d["metadata"]["name"]
    for c in spec.get("initContainers", []) + spec.get("containers", []):
        for e in c.get("envFrom", []):
            if e.get("secretRef", {}).get("name") == TOKENS:
                wrong.append(f"{d['kind']}/{workload}/{c['name']}: takes every key of {TOKENS}")
        for e in c.get("env", []):
            ref = e.get("valueFrom", {}).get("secretKeyRef", {})
            if ref.get("name") == TOKENS and ref.get("key") not in MAY_HOLD.get(workload, set()):
                wrong.append(f"{d['kind']}/{workload}/{c['name']}: holds {TOKENS}/{ref.get('key')}")
if wrong:
    print("tokens beyond a pod's role:\n  " + "\n  ".join(wrong), file=sys.stderr)
    sys.exit(1)
for d in docs:
    spec = d.get("spec", {}).get("template", {}).get("spec")
    if not spec:
        continue
    for c in spec.get("initContainers", []) + spec.get("containers", []):
        env = dict(config)
        for e in c.get("env", []):
            env[e["name"]] = e.get("value", f"<{e['name']}>")
        def expand(arg):
            return re.sub(r"\$\((\w+)\)", lambda m: str(env[m.group(1)]), arg)
        name = f"{d['kind']}/{d['metadata']['name']}/{c['name']}"
        print("args\t" + name + "\t" + json.dumps([expand(a) for a in c.get("args", [])]))
PY
  while IFS=$'\t' read -r kind what args; do
    case $kind in
      recipe) "$BIN" recipe --recipe "$what" > /dev/null || return 1 ;;
      args)
        mapfile -t argv < <(python3 -c 'import json,sys; print("\n".join(json.loads(sys.argv[1])))' "$args")
        "$BIN" check-args -- "${argv[@]}" > /dev/null || { echo "$what: the arguments do not parse" >&2; return 1; } ;;
    esac
  done < "$work/lines"
}

for dir in deploy/base deploy/overlays/*/; do
  kubectl kustomize "$dir" > "$work/rendered.yaml"
  check_rendered "$work/rendered.yaml"
  echo "ok: ${dir%/}"
done

# must_refuse FILE SED_EXPRESSION WHAT: the base with FILE (in deploy/base) edited by
# SED_EXPRESSION must fail the check; WHAT names the mistake when it does not.
must_refuse() {
  rm -rf "$work/broken" && cp -r deploy "$work/broken"
  sed -i "$2" "$work/broken/base/$1"
  kubectl kustomize "$work/broken/base" > "$work/broken.yaml"
  if check_rendered "$work/broken.yaml" > /dev/null 2>&1; then
    echo "$3 passed the check" >&2
    exit 1
  fi
}

# Each kind of mistake must fail: a field of the wrong type, an argument the binary does
# not know, and a token beyond the pod's role.
must_refuse workers.yaml 's/^  replicas: 4$/  replicas: "four"/' 'a manifest with replicas: "four"'
must_refuse workers.yaml 's/--drain-deadline-secs=20/--drain-deadline=20/' "a worker with an unknown argument"
must_refuse workers.yaml 's/key: worker-token}/key: token}/' "a worker pod holding the full token"
must_refuse evaluator.yaml 's/key: client-token}/key: token}/' "an evaluator pod holding the full token"
echo "ok: broken manifests are refused"
