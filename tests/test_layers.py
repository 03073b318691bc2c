"""The architecture as a test: imports point down the layers, nobody uses another module's
private names, and the CLI's commands are imported statically (tools see every arrow)."""

from __future__ import annotations

import ast

from .conftest import ROOT

PACKAGE = ROOT / "fieldnav"
# lower number = lower layer; a module may import its own layer or any lower one
RANK = {"core": 0, "clock": 0, "devices": 1, "log": 1, "rig": 2, "sim": 3, "trial": 4, "sweep": 5,
        "app": 6}


def modules() -> list[tuple[str, ast.Module]]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out.append((name, ast.parse(path.read_text(), str(path))))
    return out


def layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "fieldnav" and len(parts) > 1 else None


def imports(tree: ast.Module) -> list[ast.ImportFrom]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module
            and n.level == 0]


def test_imports_point_down_the_layers() -> None:
    upward = []
    for name, tree in modules():
        me = layer(name)
        if me not in RANK:
            continue
        for node in imports(tree):
            other = layer(node.module or "")
            if other in RANK and RANK[other] > RANK[me]:
                upward.append(f"{name} imports {node.module}")
            if me == "log" and other == "devices":
                upward.append(f"{name} imports {node.module} (log sits beside devices)")
    assert upward == []


def test_no_private_names_across_modules() -> None:
    leaks = []
    for name, tree in modules():
        for node in imports(tree):
            if not (node.module or "").startswith("fieldnav"):
                continue
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    leaks.append(f"{name} imports {node.module}.{alias.name}")
    assert leaks == []


def test_the_cli_imports_its_commands_statically() -> None:
    text = (PACKAGE / "app" / "cli.py").read_text()
    assert "import_module" not in text
    assert "from fieldnav.app.commands import" in text


def test_device_names_only_in_their_own_packages() -> None:
    """A device's name is spelt only in its own package (``devices/<kind>/``), its emulator
    (``sim/emulators/``) and the registries; everything else loops over the registry."""
    from fieldnav.devices.registry import NAMES
    names = set(NAMES) | {"jackal-mcu", "jackal_mcu"}
    own = tuple(f"fieldnav.devices.{n}." for n in (*NAMES, "jackal_mcu"))
    allowed = ("fieldnav.devices.registry", "fieldnav.sim.emulators.")
    # coordinate frames of the log's transform tree, named after the sensors mounted there
    frames = {("fieldnav.log.writer", "gnss"), ("fieldnav.log.writer", "lidar")}
    found = []
    for name, tree in modules():
        if name.startswith(own) or name.startswith(allowed):
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value in names \
                    and (name, node.value) not in frames:
                found.append(f"{name}:{node.lineno} {node.value!r}")
    assert found == []
