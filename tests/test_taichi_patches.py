"""The front end's memos (taigran/taichi_patches.py) hand Taichi the strings and source it computes itself."""

import pytest
import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

import taigran  # noqa: F401 - installs the memos

memoized = ASTTransformerContext.get_pos_info


@ti.func
def _twice(x):
    y = x
    if x > 0:
        y = x * 2.0
    for k in range(2):
        y += ti.cast(k, ti.f64)
    return y


def test_the_memos_are_installed_when_taigran_is_imported():
    assert hasattr(memoized, "memo") and hasattr(kernel_impl.getsourcelines, "original")


def test_every_position_string_is_the_one_taichi_computes(monkeypatch):
    calls, differ = [0], []

    def checked(self, node):
        calls[0] += 1
        got, want = memoized(self, node), memoized.original(self, node)
        if got != want:
            differ.append((got, want))
        return got

    monkeypatch.setattr(ASTTransformerContext, "get_pos_info", checked)
    field = ti.field(ti.f64, shape=3)

    @ti.kernel
    def uses_it_at_three_sites():
        for i in range(3):
            # fmt: off
            field[i] = _twice(1.0 * i) + _twice(
                2.0
            )  # a node over two lines
            # fmt: on
            field[i] += _twice(field[i])

    before = len(memoized.memo)
    uses_it_at_three_sites()
    assert field.to_numpy().tolist() == [19.0, 25.0, 31.0]  # _twice(x) = 2x + 1 for x > 0, else x + 1
    assert calls[0] > 50 and not differ
    # the function inlined three times: its nodes formatted once
    assert len(memoized.memo) - before < calls[0]


def test_an_error_inside_an_inlined_function_names_its_line():
    @ti.func
    def broken(x):
        return x + not_defined  # noqa: F821

    @ti.kernel
    def calls_it() -> ti.f64:
        return broken(1.0) + broken(2.0)

    with pytest.raises(Exception) as raised:
        calls_it()
    message = str(raised.value)
    line = broken.func.func.__code__.co_firstlineno + 2
    assert f"line {line}, in broken" in message and "not_defined" in message and "^" in message


def test_source_lines_are_the_functions_and_a_caller_cannot_change_them():
    fn = _twice.func.func
    lines, start = kernel_impl.getsourcelines(fn)
    assert (lines, start) == kernel_impl.getsourcelines.original(fn)
    lines.append("garbage")
    assert kernel_impl.getsourcelines(fn)[0][-1] != "garbage"
    assert kernel_impl.getsourcefile(fn) == __file__
