import re

import torchrl_dsc


def test_version_is_pep440():
    assert re.fullmatch(r"\d+\.\d+\.\d+(\.dev\d+|rc\d+|a\d+|b\d+)?", torchrl_dsc.__version__)


def test_version_matches_distribution_metadata():
    from importlib.metadata import version

    assert version("torchrl-dsc") == torchrl_dsc.__version__


def _private_uses(root):
    """Every ``x._name`` whose ``_name`` the package itself never defines, every ``from torch... import _x`` and
    every ``torch.ops``: a private name of torch, tensordict or torchrl (or of another library)."""
    import ast

    trees = {f: ast.parse(f.read_text()) for f in sorted(root.rglob("*.py"))}
    ours = set()
    for tree in trees.values():
        for n in ast.walk(tree):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                ours.add(n.name)
            elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
                ours.add(n.attr)
            elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                ours.add(n.id)
            elif isinstance(n, ast.arg):
                ours.add(n.arg)
            elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "register_buffer"
                  and n.args and isinstance(n.args[0], ast.Constant)):
                ours.add(n.args[0].value)
    found = []
    for f, tree in trees.items():
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__"):
                if n.attr not in ours:
                    found.append(f"{f.name}:{n.lineno} .{n.attr}")
            elif isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] in ("torch", "tensordict", "torchrl"):
                parts = (n.module or "").split(".") + [a.name for a in n.names]
                if any(p.startswith("_") for p in parts):
                    found.append(f"{f.name}:{n.lineno} from {n.module} import {[a.name for a in n.names]}")
            if (isinstance(n, ast.Attribute) and n.attr == "ops" and isinstance(n.value, ast.Name)
                    and n.value.id == "torch"):
                found.append(f"{f.name}:{n.lineno} torch.ops")
    return found


def test_the_package_uses_no_private_name_of_torch_tensordict_or_torchrl():
    from pathlib import Path

    import torchrl_dsc

    assert _private_uses(Path(torchrl_dsc.__file__).parent) == []


def test_the_private_name_check_finds_private_calls(tmp_path):
    (tmp_path / "m.py").write_text("import torch\nfrom torch._C import _x\n\n\ndef f(td, rb):\n"
                                   "    torch.ops.aten.mm(1, 2)\n    return td._new_unsafe(rb._storage)\n")
    found = {line.split(" ", 1)[1] for line in _private_uses(tmp_path)}
    assert found == {"from torch._C import ['_x']", "torch.ops", "._new_unsafe", "._storage"}
