"""No function of the package is over 120 lines of code (docstrings, comments and blank
lines not counted), read from the source with ast."""

import ast
from pathlib import Path

import bmppc_control

LIMIT = 120
PACKAGE = Path(bmppc_control.__file__).parent
#: Functions over the limit today, in modules outside issue 28's driver work, by
#: "module path:function name" (remove an entry when its function is split).
KNOWN = frozenset()


def code_lines(fn: ast.AST, lines: list[str]) -> int:
    """Lines of `fn` that hold code: not blank, not only a comment, not its docstring."""
    skip = set()
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        skip = set(range(body[0].lineno, body[0].end_lineno + 1))
    first = min([fn.lineno] + [d.lineno for d in fn.decorator_list])
    count = 0
    for k in range(first, fn.end_lineno + 1):
        text = lines[k - 1].strip()
        if k not in skip and text and not text.startswith("#"):
            count += 1
    return count


def long_functions(limit: int = LIMIT) -> dict[str, int]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        source = path.read_text()
        lines = source.splitlines()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = code_lines(node, lines)
                if n > limit:
                    found[f"{path.relative_to(PACKAGE).as_posix()}:{node.name}"] = n
    return found


def test_the_counter_counts_code_lines_only():
    src = ('def f(x):\n    """Doc\n\n    more doc."""\n    # a comment\n\n    y = x + 1\n'
           '    return (y,\n            y)\n')
    tree = ast.parse(src)
    assert code_lines(tree.body[0], src.splitlines()) == 4   # def, y =, return (y, and y)


def test_no_function_is_over_the_limit():
    found = long_functions()
    assert set(found) <= KNOWN, {k: v for k, v in found.items() if k not in KNOWN}


def test_the_known_exceptions_are_still_over_the_limit():
    # an exception that no longer applies is removed from KNOWN, so it cannot come back
    assert KNOWN <= set(long_functions())
