"""The parts' import rules (README.md, "Layout"), checked on the source: each part imports only
the parts before it, and nothing in the package imports the experiment part."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {  # part -> modules of ours it may import (prefixes)
    "skill": ("sacgmm_jax.skill", "sacgmm_jax._compat"),
    "rl": ("sacgmm_jax.rl", "sacgmm_jax._compat"),
    "refine": ("sacgmm_jax.skill", "sacgmm_jax.rl", "sacgmm_jax.refine", "sacgmm_jax._compat", "envs.base"),
}


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {f"{node.module}.{a.name}" for a in node.names} | {node.module}
    return {m for m in out if m.split(".")[0] in ("sacgmm_jax", "envs")}


def _ok(module: str, allowed: tuple[str, ...]) -> bool:
    return any(module == a or module.startswith(a + ".") or a.startswith(module + ".") for a in allowed)


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_part_imports_only_the_parts_before_it(part):
    files = sorted((ROOT / "sacgmm_jax" / part).glob("*.py"))
    assert files
    bad = {f.name: sorted(m for m in _imports(f) if not _ok(m, ALLOWED[part])) for f in files}
    assert not {k: v for k, v in bad.items() if v}, bad


def test_envs_import_nothing_of_the_package():
    bad = {f.name: sorted(m for m in _imports(f) if m.startswith("sacgmm_jax")) for f in (ROOT / "envs").glob("*.py")}
    assert not {k: v for k, v in bad.items() if v}, bad


def test_nothing_in_the_package_imports_the_experiment_part():
    files = [f for f in (ROOT / "sacgmm_jax").rglob("*.py") if "experiment" not in f.parts]
    bad = {str(f.relative_to(ROOT)): sorted(m for m in _imports(f) if m.startswith("sacgmm_jax.experiment"))
           for f in files}
    assert not {k: v for k, v in bad.items() if v}, bad
