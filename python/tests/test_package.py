"""The package's stubs and example stay true to it."""

import ast
import inspect
import os
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]


def stub_names():
    tree = ast.parse((PACKAGE / "epicycle" / "__init__.pyi").read_text())
    top = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            top[node.name] = node
    return top


def test_the_stubs_name_what_the_package_has(epicycle):
    stubs = stub_names()
    for name in epicycle.__all__:
        if name != "__version__":
            assert name in stubs, f"{name} has no stub"
    for name, node in stubs.items():
        obj = getattr(epicycle, name)
        if isinstance(node, ast.ClassDef):
            for member in node.body:
                if isinstance(member, ast.FunctionDef) and not member.name.startswith("__"):
                    assert hasattr(obj, member.name), f"{name}.{member.name} is not there"
        elif inspect.isfunction(obj):
            # The Python wrappers' own parameters are in the stub.
            stubbed = {a.arg for a in node.args.args + node.args.kwonlyargs}
            params = inspect.signature(obj).parameters.values()
            own = {p.name for p in params if p.kind is not p.VAR_KEYWORD}
            assert own <= stubbed, f"{name}: {own - stubbed} not in the stub"
            # The settings it passes on are the extension's.
            inner = getattr(epicycle._epicycle, name, None)
            if inner is not None:
                theirs = set(inspect.signature(inner).parameters)
                assert stubbed - own <= theirs, f"{name}: {stubbed - own - theirs} not taken"


def test_the_example_runs(epicycle):
    env = dict(os.environ, PYTHONPATH=str(PACKAGE))
    done = subprocess.run(
        [sys.executable, str(PACKAGE / "examples" / "diagnose_dataset.py")],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("sun:large") == 2 and "error" not in done.stdout
