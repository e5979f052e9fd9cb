"""Modules use each other's public names only.

The check walks every ``.py`` file of the :mod:`kstereo` package with :mod:`ast` and reports

- ``from kstereo.X import _name`` where ``_name`` (single leading underscore, not a dunder) is not a
  submodule and ``kstereo.X`` is a different module than the importing file;
- an import of a private module (a dotted path with a ``_name`` component, e.g.
  ``kstereo.matching._zncc_kernel``) from outside the package that holds it (``kstereo.matching``
  and its subpackages may use it, but only its public names).

Relative imports are resolved against the importing file's package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import kstereo

PACKAGE = "kstereo"
ROOT = Path(kstereo.__file__).resolve().parent


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_name(path: Path, root: Path, package: str) -> tuple[str, bool]:
    """Dotted module name of ``path`` under ``root`` and whether it is a package ``__init__``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_init = parts[-1] == "__init__"
    if is_init:
        parts = parts[:-1]
    return ".".join([package, *parts]), is_init


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _resolve(node: ast.ImportFrom, module: str, is_init: bool) -> str | None:
    if not node.level:
        return node.module
    base = module.split(".") if is_init else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    if not base:
        return None
    return ".".join(base + ([node.module] if node.module else []))


def _private_module_violation(target: str, importer: str, package: str) -> str | None:
    """The first private component of ``target`` whose parent package ``importer`` is not within."""
    parts = target.split(".")
    if parts[0] != package:
        return None
    for i, part in enumerate(parts[1:], start=1):
        if _is_private(part):
            parent = ".".join(parts[:i])
            if not _within(importer, parent):
                return ".".join(parts[: i + 1])
            return None
    return None


def find_violations(
    source: str,
    module: str,
    *,
    is_init: bool = False,
    is_module=lambda dotted: False,
    package: str = PACKAGE,
    filename: str = "<string>",
) -> list[str]:
    """``file:line: name`` for each import of another module's private name in ``source``.

    Args:
        source: Python source of the importing module.
        module: dotted name of the importing module (the package for an ``__init__``).
        is_init: whether the source is a package's ``__init__.py``.
        is_module: tells whether a dotted name is a module of the package (so that
            ``from pkg import _sub`` imports a private module, not a private name).
        package: only imports of this top-level package are checked.
        filename: used in the messages.
    """
    found: list[str] = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                bad = _private_module_violation(alias.name, module, package)
                if bad:
                    found.append(f"{filename}:{node.lineno}: {bad} (private module)")
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, module, is_init)
            if target is None or target.split(".")[0] != package:
                continue
            bad = _private_module_violation(target, module, package)
            if bad:
                found.append(f"{filename}:{node.lineno}: {bad} (private module)")
                continue
            for alias in node.names:
                if not _is_private(alias.name):
                    continue
                dotted = f"{target}.{alias.name}"
                line = getattr(alias, "lineno", node.lineno)  # the name's own line in a multi-line import
                if is_module(dotted):
                    bad = _private_module_violation(dotted, module, package)
                    if bad:
                        found.append(f"{filename}:{line}: {bad} (private module)")
                elif target != module:
                    found.append(f"{filename}:{line}: {alias.name} (private name of {target})")
    return sorted(found, key=lambda message: int(message.split(":")[1]))


def _is_package_module(dotted: str) -> bool:
    parts = dotted.split(".")
    if parts[0] != PACKAGE:
        return False
    path = ROOT.joinpath(*parts[1:])
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def package_violations() -> list[str]:
    found: list[str] = []
    for path in sorted(ROOT.rglob("*.py")):
        module, is_init = _module_name(path, ROOT, PACKAGE)
        rel = path.relative_to(ROOT.parent).as_posix()
        found += find_violations(
            path.read_text(encoding="utf-8"),
            module,
            is_init=is_init,
            is_module=_is_package_module,
            filename=rel,
        )
    return found


def test_checker_finds_private_imports():
    source = (
        "from kstereo.matching.zncc import DEFAULT_EPS, _center\n"  # another module's private name
        "from kstereo.models.settings import (\n"
        "    check_widths,\n"
        "    _evidence_weights,\n"  # multi-line import
        ")\n"
        "from kstereo.matching import _zncc_kernel\n"  # private module of another subpackage
        "import kstereo.matching._zncc_kernel as kernel\n"
        "from kstereo.matching._zncc_kernel import row_window_sums\n"
        "from ..matching.zncc import _check_settings\n"  # relative
        "from kstereo import __version__\n"  # dunders are public
        "from kstereo.inference.pipeline import _own\n"  # own module
        "from torch import _C\n"  # other packages are not checked
        "def f():\n"
        "    from kstereo.matching.cues import _late\n"  # local import
    )
    found = find_violations(
        source,
        "kstereo.inference.pipeline",
        is_module=lambda dotted: dotted == "kstereo.matching._zncc_kernel",
    )
    names = sorted(line.split(": ", 1)[1] for line in found)
    assert names == sorted(
        [
            "_center (private name of kstereo.matching.zncc)",
            "_evidence_weights (private name of kstereo.models.settings)",
            "kstereo.matching._zncc_kernel (private module)",
            "kstereo.matching._zncc_kernel (private module)",
            "kstereo.matching._zncc_kernel (private module)",
            "_check_settings (private name of kstereo.matching.zncc)",
            "_late (private name of kstereo.matching.cues)",
        ]
    ), found
    assert "<string>:4: _evidence_weights (private name of kstereo.models.settings)" in found


def test_checker_allows_private_modules_within_their_package():
    source = (
        "from kstereo.matching import _zncc_kernel as kernel\n"
        "from kstereo.matching._zncc_kernel import row_window_sums\n"
        "from . import _zncc_band\n"
        "from ._zncc_kernel import _column_product\n"  # but only its public names
    )
    found = find_violations(
        source,
        "kstereo.matching.hierarchical",
        is_module=lambda dotted: dotted in ("kstereo.matching._zncc_kernel", "kstereo.matching._zncc_band"),
    )
    assert found == ["<string>:4: _column_product (private name of kstereo.matching._zncc_kernel)"]


def test_checker_resolves_relative_imports_in_packages():
    source = "from .zncc import _center\nfrom . import _x\nfrom .. import _y\n"
    found = find_violations(source, "kstereo.matching", is_init=True)
    assert found == [
        "<string>:1: _center (private name of kstereo.matching.zncc)",
        "<string>:3: _y (private name of kstereo)",
    ]


def test_package_modules_import_public_names_only():
    assert (ROOT / "matching" / "zncc.py").is_file()  # the walk reads the package, not an empty folder
    found = package_violations()
    assert not found, "imports of another module's private names:\n" + "\n".join(found)
