"""The import layers of the project (README, "Architecture"): every import points down.

1. core (``hfgat``'s shared modules): messages, keys, configs, identities, process plumbing;
2. maths two kinds of process share: ``fedmath`` (UAVs and regional servers), ``compliance``
   (UAVs and ledger peers);
3. the processes: ``agents``, ``sim_world``, ``regional_server``, ``ledger``, the router;
4. orchestration: the CLI, the launcher, training, the benchmarks, figures, fault injection.

A module may import one of a lower layer, or one of its own package in its own layer;
never a higher layer, nor another package of its own layer. The imports are read from
the source (every ``import`` statement, in functions too), not from a running process.
"""

import ast
from pathlib import Path

from conftest import ROOT

CORE = {"errors", "wire", "keys", "config", "identity", "ed25519", "proc", "stats", "control", "guard", "zconf", "regions",
        "progress", "decisions", "metrics", "membership", "fields", "records", "dht_wire", "ledger_wire", "pki", "acl", "report"}
ROOF = {"cli", "cli_bench", "__main__", "launcher", "run_options", "results", "options", "training", "bench", "figures", "netfault",
        "roles", "enroll", "collect", "expert", "imitation"}
PACKAGES = ("hfgat", "fedmath", "compliance", "agents", "sim_world", "regional_server", "ledger")


def layer(module: str) -> int:
    """The layer of a project module (dotted name)."""
    top, _, rest = module.partition(".")
    sub = rest.split(".")[0]
    if top == "hfgat":
        if sub in ("", "__init__") or sub in CORE:
            return 1
        if sub == "router":
            return 3
        assert sub in ROOF, f"hfgat.{sub}: not in the layer map of tests/test_import_layers.py"
        return 4
    return {"fedmath": 2, "compliance": 2}.get(top, 3)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports(module: str, path: Path) -> list[tuple[str, list[str], int]]:
    """(imported project module, names taken from it, line) for every import statement."""
    is_pkg = path.name == "__init__.py"
    here = module.split(".") if is_pkg else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append((sub, [], node.lineno) if sub in MODULES else (base, [a.name], node.lineno))
    return [(m, names, line) for m, names, line in found if m.split(".")[0] in PACKAGES]


EDGES = {m: _imports(m, p) for m, p in MODULES.items()}


def test_every_import_points_down_or_stays_in_its_package():
    bad = []
    for src, imports in EDGES.items():
        for dst, _, line in imports:
            if dst == src:
                continue
            same_package = src.split(".")[0] == dst.split(".")[0] and layer(src) == layer(dst)
            if not (layer(dst) < layer(src) or same_package):
                bad.append(f"{MODULES[src].relative_to(ROOT)}:{line}: {src} (layer {layer(src)}) imports {dst} "
                           f"(layer {layer(dst)})")
    assert not bad, "imports that do not point down:\n" + "\n".join(bad)


def test_no_two_modules_import_each_other():
    direct = {src: {dst for dst, _, _ in imports} for src, imports in EDGES.items()}
    pairs = sorted({tuple(sorted((a, b))) for a, ds in direct.items() for b in ds if b != a and a in direct.get(b, ())})
    assert not pairs, f"modules that import each other: {pairs}"


def test_no_private_name_is_imported_across_packages():
    bad = [f"{src} imports {name} from {dst}" for src, imports in EDGES.items() for dst, names, _ in imports
           for name in names if name.startswith("_") and src.split(".")[0] != dst.split(".")[0]]
    bad += [f"{src} imports the private module {dst}" for src, imports in EDGES.items() for dst, _, _ in imports
            if any(p.startswith("_") and not p.startswith("__") for p in dst.split(".")) and
            src.split(".")[0] != dst.split(".")[0]]
    assert not bad, "\n".join(bad)


def test_the_layer_map_knows_every_module():
    assert {layer(m) for m in MODULES} == {1, 2, 3, 4}
    assert "ledger.peer" in EDGES and any(d == "hfgat.ed25519" for d, _, _ in EDGES["ledger.hashgraph"])


MAX_MODULE_LINES = 600


def test_no_module_is_too_big_to_read():
    """One concept per module: none outside tests/ over MAX_MODULE_LINES lines."""
    big = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"
