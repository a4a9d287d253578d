"""C99 float source from Python arithmetic: the `ops` of finger_rl.sim.equations as a tracer.

A function of finger_rl.sim.equations run on CExpr values, with a CTrace as its `ops`, records
each operation as one C statement, `const float tN = <a> <op> <b>;` (or `const double`, with cos,
for CTrace(ctype="double"): the hardware policy's controller), in the order Python evaluates
them (the C compiler keeps it: no -ffast-math), and returns CExpr naming the results. So the
exported C computes the chain's terms with the very equations, and in the very order, that the
Python and torch forms do. An expression met twice (the same text) is written once. The trace
counts what it writes: FLOPs (each +, -, *, / and negation) and cosf calls, which the export's
cost estimate quotes. Sines are written as cosf(x - BASE_HALF_PI) (within 1e-7): GCC fuses a
sinf and a cosf of one angle into sincosf, which is outside C99.
"""

from __future__ import annotations

import numpy as np

from finger_rl.deploy.cliteral import double_literal, float_literal

HALF_PI = "BASE_HALF_PI"  # the C constant (residual.c_chain_constants writes it)


class CExpr:
    """A value in the traced C: an identifier, an input's text or a float literal."""

    __slots__ = ("text", "trace")

    def __init__(self, text: str, trace: CTrace):
        self.text, self.trace = text, trace

    def __str__(self):
        return self.text

    def _binary(self, op, other, reverse=False):
        other = self.trace.wrap(other)
        a, b = (other, self) if reverse else (self, other)
        return self.trace.emit(f"{a} {op} {b}", flops=1)

    def __add__(self, o):
        return self._binary("+", o)

    def __radd__(self, o):
        return self._binary("+", o, reverse=True)

    def __sub__(self, o):
        return self._binary("-", o)

    def __rsub__(self, o):
        return self._binary("-", o, reverse=True)

    def __mul__(self, o):
        return self._binary("*", o)

    def __rmul__(self, o):
        return self._binary("*", o, reverse=True)

    def __truediv__(self, o):
        return self._binary("/", o)

    def __rtruediv__(self, o):
        return self._binary("/", o, reverse=True)

    def __neg__(self):
        return self.trace.emit(f"-{self}", flops=1)


class CTrace:
    """The recorder, and the `ops` namespace (cos, sin) of the traced functions."""

    def __init__(self, prefix: str = "t", ctype: str = "float"):
        if ctype not in ("float", "double"):
            raise ValueError(f"ctype must be float or double, got {ctype!r}")
        self.prefix, self.ctype = prefix, ctype
        self._cos = "cosf" if ctype == "float" else "cos"
        self.lines: list[str] = []
        self.flops = self.cosf = 0
        self._names: dict[str, str] = {}

    def symbol(self, text: str) -> CExpr:
        """An input: a C identifier or expression the traced code reads (q[0], BASE_A)."""
        return CExpr(text, self)

    def wrap(self, value) -> CExpr:
        """value as a CExpr: a Python number becomes a float literal."""
        if isinstance(value, CExpr):
            return value
        text = float_literal(np.float32(value)) if self.ctype == "float" else double_literal(value)
        return CExpr(text, self)

    def emit(self, text: str, flops: int = 0, cosf: int = 0) -> CExpr:
        if text not in self._names:
            name = f"{self.prefix}{len(self.lines)}"
            self.lines.append(f"const {self.ctype} {name} = {text};")
            self._names[text] = name
            self.flops += flops
            self.cosf += cosf
        return CExpr(self._names[text], self)

    def cos(self, x) -> CExpr:
        return self.emit(f"{self._cos}({self.wrap(x)})", cosf=1)

    def sin(self, x) -> CExpr:
        return self.cos(self.wrap(x) - self.symbol(HALF_PI))

    def body(self, indent: str = "    ") -> str:
        """The recorded statements, one a line."""
        return "".join(f"{indent}{line}\n" for line in self.lines)
