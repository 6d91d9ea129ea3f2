"""Branch-weight hints for the generated fixed-point step (firmware_model/fixed/codegen.py).

`unlikely(cond)` is `cond` -- the same boolean, nothing computed -- passed through LLVM's
`llvm.expect.i1(cond, false)`: LLVM then lays the branch it guards out of the straight-line path
(the cold blocks moved behind the hot code, the hot path a run of not-taken branches). The
generator wraps with it the test of every branch that records a flag or a saturation count
(`status[...]` written first in its body): the operand clamps, the overflow checks, the declared
saturating points, the division-by-zero and negative-radicand tests. Measured: the 4-corner
afsmc-eq-fixed step 1.28 -> 1.16 us in a scratch A/B (docs/performance.md, "The fixed-point
step", twelfth session). A hint only: the bits cannot change (tests/test_fixed_gen.py compares the generated
step with the generic one on every array, and checks `unlikely` on both values).
"""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


@intrinsic
def unlikely(typingctx, cond):
    """cond (a boolean), hinted to LLVM as usually False."""
    if not isinstance(cond, types.Boolean):
        return None

    def codegen(context, builder, signature, args):
        i1 = ir.IntType(1)
        expect = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i1, [i1, i1]), "llvm.expect.i1")
        return builder.call(expect, [args[0], ir.Constant(i1, 0)])

    return types.boolean(cond), codegen
