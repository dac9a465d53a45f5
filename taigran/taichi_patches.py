"""Memos in Taichi 1.7's Python front end: the same strings and source, computed once instead of at every use.

Taichi turns a kernel into its IR by walking the Python AST of the kernel and of every ``ti.func`` it
inlines, once per call site. For every node it formats the node's source position (file, line and a caret
line, word-wrapped by ``textwrap``) for its error messages, and for every inlined function it reads the
function's source again (``inspect.getsourcelines``). Both depend only on the function and the node's
place in it, and the front end runs even when the offline cache holds the compiled kernel. Memoized,
each is computed once per process: the strings handed to Taichi are the same, so are the kernels.

Nothing here changes what is compiled. If Taichi's internals are not the ones these memos were written for
(another version), nothing is patched.
"""

from __future__ import annotations

import weakref

_PATCHED = False


def _position_key(ctx, node) -> tuple:
    """Everything ``ASTTransformerContext.get_pos_info`` reads: the function (its source, file and start line)
    and where the node is in it (for a compound statement, also where its body starts)."""
    body = getattr(node, "body", None)
    first = body[0].lineno if isinstance(body, list) and body and hasattr(body[0], "lineno") else None
    return (ctx.func.func, ctx.file, ctx.lineno_offset, ctx.indent, type(node), node.lineno, node.end_lineno,
            node.col_offset, node.end_col_offset, first)  # fmt: skip


def _memoize_positions(context_class) -> None:
    original = context_class.get_pos_info
    memo: dict[tuple, str] = {}

    def get_pos_info(self, node):
        try:
            key = _position_key(self, node)
        except (AttributeError, TypeError):  # a node or context of a shape not seen: Taichi's own way
            return original(self, node)
        info = memo.get(key)
        if info is None:
            info = memo[key] = original(self, node)
        return info

    get_pos_info.original = original
    get_pos_info.memo = memo
    context_class.get_pos_info = get_pos_info


def _memoize_source(module) -> None:
    """``getsourcelines`` and ``getsourcefile`` as ``module`` (taichi.lang.kernel_impl) calls them, by function."""
    lines_of, file_of = module.getsourcelines, module.getsourcefile
    lines_memo: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
    file_memo: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def getsourcelines(obj):
        try:
            lines, start = lines_memo[obj]
        except (KeyError, TypeError):
            lines, start = lines_of(obj)
            try:
                lines_memo[obj] = (list(lines), start)
            except TypeError:  # not weakly referable: not memoized
                return lines, start
        return list(lines), start

    def getsourcefile(obj):
        try:
            return file_memo[obj]
        except (KeyError, TypeError):
            path = file_of(obj)
            try:
                file_memo[obj] = path
            except TypeError:
                pass
            return path

    getsourcelines.original, getsourcefile.original = lines_of, file_of
    module.getsourcelines, module.getsourcefile = getsourcelines, getsourcefile


def apply() -> bool:
    """Install the memos (once); whether they are installed."""
    global _PATCHED
    if _PATCHED:
        return True
    try:
        from taichi.lang import kernel_impl
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:
        return False
    wanted = (hasattr(ASTTransformerContext, "get_pos_info") and hasattr(kernel_impl, "getsourcelines")
              and hasattr(kernel_impl, "getsourcefile"))  # fmt: skip
    if not wanted:
        return False
    _memoize_positions(ASTTransformerContext)
    _memoize_source(kernel_impl)
    _PATCHED = True
    return True
