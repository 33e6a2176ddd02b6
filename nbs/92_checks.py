# %% [markdown]
# # Argument checks
#
# > The two type tests every module's argument checks share: an integer and a real number, neither a bool.

# %%
#| default_exp checks

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import numbers
import numpy as np

# %%
from fractions import Fraction
import torch


# %% [markdown]
# Every public function and configuration of the package checks its arguments and names the one that is wrong
# (`stein`, `core`, `planning`, `agent`, `baselines`, `runs`). Two tests recur in all of them. In Python `True` is an
# `int` (`isinstance(True, int)` holds, and `True + True == 2`), so "a positive integer" accepts `True` unless told
# otherwise, and numpy's `np.bool_` joins it; numpy's own integers and floats, on the other hand, are not `int` or
# `float` but are registered with the abstract `numbers.Integral` and `numbers.Real`. The package therefore asks for
# `numbers.Integral` / `numbers.Real` and refuses both kinds of bool, in one place, so that every module answers the same
# way. A 0-d torch tensor is neither: a setting is a plain number, never a tensor.

# %%
#| export
def is_int(v) -> bool:
    "An integer, Python's or numpy's, and not a bool."
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))

def is_real(v) -> bool:
    "A real number (integers included), Python's or numpy's, and not a bool."
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


# %%
show_doc(is_int)

# %%
show_doc(is_real)

# %%
cases = [(3, True, True), (np.int64(3), True, True), (np.uint8(0), True, True), (3.0, False, True),
         (np.float32(0.5), False, True), (float("nan"), False, True), (Fraction(1, 3), False, True),
         (True, False, False), (np.bool_(False), False, False), ("3", False, False), (None, False, False),
         (1j, False, False), (torch.tensor(3), False, False), ([3], False, False)]
for v, want_int, want_real in cases:
    assert (is_int(v), is_real(v)) == (want_int, want_real), (v, is_int(v), is_real(v))
assert isinstance(True, int) and isinstance(np.int64(3), numbers.Integral) and not isinstance(np.int64(3), int)
print(f"{len(cases)} cases: bools refused, numpy's numbers accepted, NaN is a real number (range checks refuse it)")
