#!/usr/bin/python3
"""Structural test of deploy/k8s (no cluster, no kubectl): every YAML file parses; each
kustomization lists files that exist; in what each overlay deploys, every Deployment and
StatefulSet has liveness and readiness probes, requests and limits on every container and the
required securityContext; no secret value is inline; every ConfigMap, Secret, PVC and autoscaling
target referenced exists (Secrets: named in deploy/README.md, since they are made there, never
committed). PyYAML (Debian's python3-yaml) parses; the checks then run against broken copies to
prove that each of them can fail.

Usage: k8s_manifests_test.py DEPLOY_K8S_DIR
"""
import copy
import pathlib
import re
import sys

import yaml

WORKLOADS = ("Deployment", "StatefulSet", "DaemonSet", "Job")
SECRET_NAME = re.compile(r"PASSWORD|PASSWD|TOKEN|SECRET|PRIVATE|API_?KEY|CREDENTIAL", re.I)
PASSWORD_IN_URI = re.compile(r"://[^/@\s:]+:[^/@\s]+@")


def load_all(path):
    with open(path, encoding="utf-8") as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


class Kustomization:
    """One kustomization.yaml and, through its resources, every object it deploys."""

    def __init__(self, directory, problems):
        self.dir = directory
        self.file = directory / "kustomization.yaml"
        docs = load_all(self.file)
        self.spec = docs[0] if docs else {}
        self.objects = []  # (object, file it came from)
        self.generated = {"ConfigMap": set(), "Secret": set()}
        self.children = []
        for entry in self.spec.get("resources", []):
            target = (directory / entry).resolve()
            if target.is_dir():
                if not (target / "kustomization.yaml").is_file():
                    problems.append(f"{self.file}: resource {entry} is a folder without kustomization.yaml")
                    continue
                child = Kustomization(target, problems)
                self.children.append(child)
                self.objects += child.objects
                for kind in self.generated:
                    self.generated[kind] |= child.generated[kind]
            elif target.is_file():
                self.objects += [(o, target) for o in load_all(target)]
            else:
                problems.append(f"{self.file}: resource {entry} does not exist")
        for kind, key in (("ConfigMap", "configMapGenerator"), ("Secret", "secretGenerator")):
            for gen in self.spec.get(key, []):
                name = gen.get("name")
                behavior = gen.get("behavior", "create")
                if behavior in ("merge", "replace") and name not in self.generated[kind]:
                    problems.append(f"{self.file}: {key} {name} {behavior}s a {kind} no base generates")
                self.generated[kind].add(name)
                for item in gen.get("files", []) + gen.get("envs", []):
                    source = item.split("=", 1)[-1]
                    if not (directory / source).is_file():
                        problems.append(f"{self.file}: {key} {name}: {source} does not exist")
                if kind == "Secret" and (gen.get("literals") or gen.get("envs") or gen.get("files")):
                    problems.append(f"{self.file}: secretGenerator {name} carries secret values "
                                    "in the repository (make the Secret as deploy/README.md says)")
        for patch in self.spec.get("patches", []) + self.spec.get("patchesStrategicMerge", []):
            path = patch.get("path") if isinstance(patch, dict) else patch
            if path and not (directory / path).is_file():
                problems.append(f"{self.file}: patch {path} does not exist")
            target = patch.get("target") if isinstance(patch, dict) else None
            if target:
                names = [o.get("metadata", {}).get("name", "") for o, _ in self.objects
                         if o.get("kind") == target.get("kind", o.get("kind"))]
                if not any(re.fullmatch(target.get("name", ".*"), n) for n in names):
                    problems.append(f"{self.file}: patch target {target} matches no object")


def pod_specs(obj):
    spec = obj.get("spec", {})
    if obj.get("kind") == "Job":
        return [spec.get("template", {}).get("spec", {})]
    return [spec.get("template", {}).get("spec", {})]


def check_objects(objects, generated, readme_text, where):
    """The problems of one deployable set of objects (an overlay's), as strings."""
    problems = []
    names = {}
    for obj, _ in objects:
        names.setdefault(obj.get("kind"), set()).add(obj.get("metadata", {}).get("name"))
    configmaps = names.get("ConfigMap", set()) | generated["ConfigMap"]
    pvcs = names.get("PersistentVolumeClaim", set())
    workloads = 0
    for obj, source in objects:
        kind = obj.get("kind")
        name = f"{where}: {kind} {obj.get('metadata', {}).get('name')} ({source.name})"
        if kind == "Secret" and (obj.get("data") or obj.get("stringData")):
            problems.append(f"{name}: a Secret with values in the repository")
        if kind == "HorizontalPodAutoscaler":
            ref = obj.get("spec", {}).get("scaleTargetRef", {})
            if ref.get("name") not in names.get(ref.get("kind"), set()):
                problems.append(f"{name}: scales {ref.get('kind')} {ref.get('name')}, which does not exist")
        if kind not in WORKLOADS:
            continue
        workloads += 1
        for pod in pod_specs(obj):
            psc = pod.get("securityContext", {})
            for volume in pod.get("volumes", []):
                if "configMap" in volume and volume["configMap"].get("name") not in configmaps:
                    problems.append(f"{name}: volume {volume['name']}: no ConfigMap {volume['configMap'].get('name')}")
                if "secret" in volume and volume["secret"].get("secretName") not in readme_text:
                    problems.append(f"{name}: Secret {volume['secret'].get('secretName')} is not made in deploy/README.md")
                claim = volume.get("persistentVolumeClaim", {}).get("claimName")
                if claim and claim not in pvcs:
                    problems.append(f"{name}: volume {volume['name']}: no PersistentVolumeClaim {claim}")
            containers = pod.get("containers", []) + pod.get("initContainers", [])
            if not pod.get("containers"):
                problems.append(f"{name}: no containers")
            for c in containers:
                cname = f"{name} container {c.get('name')}"
                if c in pod.get("containers", []):
                    for probe in ("livenessProbe", "readinessProbe"):
                        if not c.get(probe):
                            problems.append(f"{cname}: no {probe}")
                res = c.get("resources", {})
                for part in ("requests", "limits"):
                    for what in ("cpu", "memory"):
                        if not res.get(part, {}).get(what):
                            problems.append(f"{cname}: no resources.{part}.{what}")
                sc = c.get("securityContext", {})
                if not (sc.get("runAsNonRoot", psc.get("runAsNonRoot")) is True):
                    problems.append(f"{cname}: runAsNonRoot is not true")
                if sc.get("runAsUser", psc.get("runAsUser")) == 0:
                    problems.append(f"{cname}: runs as uid 0")
                if sc.get("readOnlyRootFilesystem") is not True:
                    problems.append(f"{cname}: readOnlyRootFilesystem is not true")
                if sc.get("allowPrivilegeEscalation") is not False:
                    problems.append(f"{cname}: allowPrivilegeEscalation is not false")
                if "ALL" not in sc.get("capabilities", {}).get("drop", []):
                    problems.append(f"{cname}: capabilities do not drop ALL")
                if sc.get("capabilities", {}).get("add") or sc.get("privileged"):
                    problems.append(f"{cname}: adds capabilities or is privileged")
                for ref in c.get("envFrom", []):
                    if "configMapRef" in ref and ref["configMapRef"].get("name") not in configmaps:
                        problems.append(f"{cname}: envFrom: no ConfigMap {ref['configMapRef'].get('name')}")
                    if "secretRef" in ref and ref["secretRef"].get("name") not in readme_text:
                        problems.append(f"{cname}: Secret {ref['secretRef'].get('name')} is not made in deploy/README.md")
                for env in c.get("env", []):
                    value_from = env.get("valueFrom", {})
                    if "value" in env and SECRET_NAME.search(env.get("name", "")):
                        problems.append(f"{cname}: env {env['name']} has an inline value (use a secretKeyRef)")
                    if "value" in env and PASSWORD_IN_URI.search(str(env["value"])):
                        problems.append(f"{cname}: env {env['name']} has a password in a URI")
                    cm = value_from.get("configMapKeyRef", {}).get("name")
                    if cm and cm not in configmaps:
                        problems.append(f"{cname}: env {env['name']}: no ConfigMap {cm}")
                    secret = value_from.get("secretKeyRef", {}).get("name")
                    if secret and secret not in readme_text:
                        problems.append(f"{cname}: Secret {secret} is not made in deploy/README.md")
                for arg in c.get("args", []) + c.get("command", []):
                    if PASSWORD_IN_URI.search(str(arg)) or re.search(r"--(token|password)=", str(arg)):
                        problems.append(f"{cname}: a secret value on the command line: {arg}")
    if workloads == 0:
        problems.append(f"{where}: deploys no workload")
    return problems


def check_tree(root, readme_text):
    problems = []
    files = sorted(list(root.rglob("*.yaml")) + list(root.rglob("*.yml")))
    if not files:
        return [f"{root}: no YAML files"], 0
    for path in files:
        try:
            docs = load_all(path)
        except yaml.YAMLError as e:
            problems.append(f"{path}: does not parse: {e}")
            continue
        text = path.read_text(encoding="utf-8")
        if "-----BEGIN" in text and "PRIVATE KEY" in text:
            problems.append(f"{path}: holds a private key")
        for doc in docs:
            if not isinstance(doc, dict):
                problems.append(f"{path}: a document that is not a mapping")
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.suffix in (".env", ".xml", ".txt", ".conf"):
            for line in path.read_text(encoding="utf-8").splitlines():
                key = line.split("=", 1)[0]
                if "=" in line and not line.lstrip().startswith("#") and SECRET_NAME.search(key):
                    problems.append(f"{path}: {key} has a value in the repository")
                if PASSWORD_IN_URI.search(line):
                    problems.append(f"{path}: a password in a URI")
    if problems:
        return problems, 0
    kustomizations = {p.parent.resolve(): None for p in root.rglob("kustomization.yaml")}
    for directory in kustomizations:
        kustomizations[directory] = Kustomization(directory, problems)
    children = {c.dir for k in kustomizations.values() for c in k.children}
    leaves = [k for d, k in kustomizations.items() if d not in children]
    if not any("overlays" in str(k.dir) for k in leaves):
        problems.append(f"{root}: no overlay")
    for k in leaves:
        problems += check_objects(k.objects, k.generated, readme_text,
                                  str(k.dir.relative_to(root.resolve())))
    base = kustomizations.get((root / "base").resolve())
    if base is None:
        problems.append(f"{root}: no base/kustomization.yaml")
    else:
        blobs = [o for o, _ in base.objects if o.get("kind") == "PersistentVolumeClaim"
                 and "ReadWriteMany" in o.get("spec", {}).get("accessModes", [])]
        if not blobs:
            problems.append(f"{root}/base: no ReadWriteMany PersistentVolumeClaim for the blobs")
    return problems, len(leaves)


def self_test(root, readme_text):
    """Each check bites: a broken copy of the base's first Deployment is reported."""
    base = Kustomization((root / "base").resolve(), [])
    index = next(i for i, (o, _) in enumerate(base.objects) if o.get("kind") == "Deployment")

    def broken(mutate):
        objects = copy.deepcopy(base.objects)
        mutate(objects[index][0]["spec"]["template"]["spec"])
        return check_objects(objects, base.generated, readme_text, "self-test")

    c0 = lambda pod: pod["containers"][0]
    cases = {
        "no livenessProbe": lambda pod: c0(pod).pop("livenessProbe"),
        "no readinessProbe": lambda pod: c0(pod).pop("readinessProbe"),
        "no resources.limits.memory": lambda pod: c0(pod)["resources"]["limits"].pop("memory"),
        "no resources.requests.cpu": lambda pod: c0(pod)["resources"]["requests"].pop("cpu"),
        "readOnlyRootFilesystem is not true":
            lambda pod: c0(pod)["securityContext"].update(readOnlyRootFilesystem=False),
        "capabilities do not drop ALL":
            lambda pod: c0(pod)["securityContext"]["capabilities"].update(drop=[]),
        "runAsNonRoot is not true": lambda pod: pod["securityContext"].pop("runAsNonRoot"),
        "has an inline value":
            lambda pod: c0(pod).setdefault("env", []).append({"name": "PGPASSWORD", "value": "x"}),
        "no ConfigMap":
            lambda pod: c0(pod).setdefault("envFrom", []).append({"configMapRef": {"name": "nope"}}),
        "is not made in deploy/README.md":
            lambda pod: c0(pod).setdefault("env", []).append(
                {"name": "X", "valueFrom": {"secretKeyRef": {"name": "undocumented-secret", "key": "k"}}}),
    }
    missed = []
    for expected, mutate in cases.items():
        if not any(expected in p for p in broken(mutate)):
            missed.append(expected)
    return missed, len(cases)


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    root = pathlib.Path(sys.argv[1])
    readme = root.parent / "README.md"
    readme_text = readme.read_text(encoding="utf-8") if readme.is_file() else ""
    if not readme_text:
        print(f"FAIL {readme}: missing (it makes the Secrets)", file=sys.stderr)
        return 1
    problems, overlays = check_tree(root, readme_text)
    problems = list(dict.fromkeys(problems))  # the base is read once per overlay too
    missed, cases = self_test(root, readme_text)
    for p in problems:
        print(f"FAIL {p}", file=sys.stderr)
    for m in missed:
        print(f"FAIL self-test: a broken Deployment was not reported ({m})", file=sys.stderr)
    if problems or missed:
        return 1
    print(f"deploy/k8s: {overlays} overlays checked, {cases} broken copies reported")
    return 0


if __name__ == "__main__":
    sys.exit(main())
