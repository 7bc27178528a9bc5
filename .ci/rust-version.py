#!/usr/bin/env python3
"""CI check: every workspace member's `rust-version` is the true minimum its dependencies demand.

For each member it walks the locked dependency tree (normal and build dependencies, as
`cargo metadata --locked` resolves them for the platforms capmesh builds for: x86_64 and
aarch64 Linux) and takes the highest `rust-version` a dependency declares. The member's own
`rust-version` must equal it: lower, and the crate claims a Rust that cannot build it (a
dependency raised its minimum); higher, and it asks for more than it needs (clippy's
`incompatible_msrv` lint, on in CI, checks capmesh's own code against the declared version).
It also checks that README.md and deploy/README.md state those versions.

Run from the repository root (`.ci/run` does): python3 .ci/rust-version.py
Exit codes: 0 all agree; 1 a mismatch (each one is named); 2 cargo metadata failed.
"""

import json
import re
import subprocess
import sys

PLATFORMS = ["x86_64-unknown-linux-gnu", "aarch64-unknown-linux-gnu"]


def version_key(version):
    """1.88 and 1.88.0 compare equal; no version sorts first."""
    if not version:
        return ()
    parts = [int(part) for part in version.split(".")]
    return tuple(parts + [0] * (3 - len(parts)))


def short(version):
    """1.88.0 -> 1.88 (how the docs and Cargo.toml write it)."""
    parts = version.split(".")
    return ".".join(parts[:2]) if len(parts) == 3 and parts[2] == "0" else version


def main():
    command = ["cargo", "metadata", "--locked", "--format-version", "1"]
    for platform in PLATFORMS:
        command += ["--filter-platform", platform]
    try:
        metadata = json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout)
    except subprocess.CalledProcessError as error:
        print(f"rust-version: {' '.join(command)} failed:\n{error.stderr}", file=sys.stderr)
        return 2

    packages = {package["id"]: package for package in metadata["packages"]}
    nodes = {node["id"]: node for node in metadata["resolve"]["nodes"]}
    members = metadata["workspace_members"]

    def tree(root):
        """Every package `root` needs to build (itself excluded): normal and build deps."""
        seen, stack = set(), [root]
        while stack:
            current = stack.pop()
            for dep in nodes[current]["deps"]:
                if any(kind["kind"] != "dev" for kind in dep["dep_kinds"]) and dep["pkg"] not in seen:
                    seen.add(dep["pkg"])
                    stack.append(dep["pkg"])
        return seen

    failures = []
    required_by_name = {}
    for member in sorted(members, key=lambda i: packages[i]["name"]):
        package = packages[member]
        declared = package.get("rust_version") or ""
        deps = tree(member)
        highest = max((packages[d].get("rust_version") or "" for d in deps), key=version_key, default="")
        culprits = sorted(
            f"{packages[d]['name']} {packages[d]['version']}"
            for d in deps
            if version_key(packages[d].get("rust_version") or "") == version_key(highest)
        )
        required_by_name[package["name"]] = short(highest)
        shown = ", ".join(culprits[:4]) + (f" and {len(culprits) - 4} more" if len(culprits) > 4 else "")
        status = "ok" if version_key(declared) == version_key(highest) else "MISMATCH"
        print(f"rust-version: {package['name']:<22} declares {declared or '(none)':<6} its tree needs {short(highest):<6} ({shown}) {status}")
        if status != "ok":
            failures.append(
                f"{package['manifest_path']}: rust-version is {declared or 'not set'}, but its dependencies "
                f"need exactly {short(highest)} ({shown}); set rust-version = \"{short(highest)}\" "
                "and update the versions README.md and deploy/README.md state"
            )

    workspace = required_by_name.get("capmesh-orchestrator")
    agent = required_by_name.get("capmesh-agent")
    docs = {
        "README.md": [rf"Rust {re.escape(str(workspace))} or newer", rf"capmesh-agent[^.]*Rust {re.escape(str(agent))}"],
        "deploy/README.md": [rf"Rust {re.escape(str(agent))} or newer"],
    }
    for path, patterns in docs.items():
        with open(path, encoding="utf-8") as file:
            text = " ".join(file.read().split())
        for pattern in patterns:
            if not re.search(pattern, text):
                failures.append(f"{path}: does not say /{pattern}/ (the minimum Rust versions the tree demands)")

    for failure in failures:
        print(f"rust-version: error: {failure}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
