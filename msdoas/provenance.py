"""Code versions for the rules: an edit inside ``msdoas/`` reruns what it affects.

Snakemake reruns a job when its inputs, params or shell command change, but it does not
know which Python code a ``python -m msdoas <command>`` runs. Each rule therefore passes
``params: code=code_version("<command>")``: a short hash of

* the CLI function of that command (``cmd_<command>`` in ``msdoas/cli.py``) and the
  ``cli.py`` helpers it calls, and
* every ``msdoas`` module that function imports, followed through their own ``msdoas``
  imports (a module's package ``__init__`` included).

Modules are hashed by their syntax tree, so comments and formatting do not rerun anything;
any change of code or docstrings does. What is not covered: the argument parser's defaults
in ``cli.py`` (the rules pass every setting explicitly) and third-party packages (pinned in
``pyproject.toml``).
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

PACKAGE = "msdoas"
PACKAGE_DIR = Path(__file__).resolve().parent


def _module_file(module: str, package_dir: Path) -> Path | None:
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    base = package_dir.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None



def _imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """The ``msdoas`` modules a syntax tree imports (anywhere, function bodies included)."""
    found: set[str] = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                source = f"{base}.{node.module}" if node.module else base
            else:
                source = node.module or ""
            found.add(source)
            # ``from msdoas import mot`` imports the module msdoas.mot
            found.update(f"{source}.{alias.name}" for alias in node.names)
    wanted = set()
    for name in found:
        if name == PACKAGE or name.startswith(PACKAGE + "."):
            parts = name.split(".")
            wanted.update(".".join(parts[:k]) for k in range(1, len(parts) + 1))
    return wanted


def _parsed(path: Path) -> ast.Module:
    stat = path.stat()
    return _parse_cached(path, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=None)
def _parse_cached(path: Path, mtime_ns: int, size: int) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def module_closure(roots: set[str], package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Every ``msdoas`` module reachable from ``roots`` by imports, with its file."""
    seen: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        path = _module_file(module, package_dir)
        if path is None:  # a name imported from a module, not a module
            continue
        seen[module] = path
        todo.extend(_imports(_parsed(path), module, path.name == "__init__.py") - set(seen))
    return seen


def _cli_functions(command: str, tree: ast.Module) -> list[ast.FunctionDef]:
    """``cmd_<command>`` and the cli.py functions it calls, transitively."""
    functions = {node.name: node for node in tree.body if isinstance(node, ast.FunctionDef)}
    name = "cmd_" + command.replace("-", "_")
    if name not in functions:
        raise KeyError(f"msdoas/cli.py has no {name}(): no command {command!r}")
    chosen: dict[str, ast.FunctionDef] = {}
    todo = [name]
    while todo:
        current = todo.pop()
        if current in chosen:
            continue
        chosen[current] = functions[current]
        todo.extend(n.id for n in ast.walk(functions[current])
                    if isinstance(n, ast.Name) and n.id in functions and n.id not in chosen)
    return [chosen[k] for k in sorted(chosen)]


def _stage(command: str, package_dir: Path) -> tuple[list[ast.FunctionDef], dict[str, Path]]:
    functions = _cli_functions(command, _parsed(package_dir / "cli.py"))
    roots: set[str] = set()
    for function in functions:
        roots |= _imports(function, f"{PACKAGE}.cli", False)
    roots.discard(f"{PACKAGE}.cli")
    return functions, module_closure(roots, package_dir)


def code_version(command: str, package_dir: Path = PACKAGE_DIR) -> str:
    """12 hex digits naming the code that ``python -m msdoas <command>`` runs."""
    functions, modules = _stage(command, Path(package_dir))
    digest = hashlib.sha256()
    for function in functions:
        digest.update(ast.dump(function).encode())
    for module, path in sorted(modules.items()):
        digest.update(module.encode())
        digest.update(ast.dump(_parsed(path)).encode())
    return digest.hexdigest()[:12]


def stage_modules(command: str, package_dir: Path = PACKAGE_DIR) -> list[str]:
    """The modules :func:`code_version` hashes for a command (to document and check it)."""
    return sorted(_stage(command, Path(package_dir))[1])
