"""Reference trajectories p*(t): safe expressions of ``t``, derivatives by ``jax.jacfwd``.

Scenario files write a reference as one expression of ``t`` per axis, e.g. the leader
reference of Fig. 3.6, ``p1*(t) = ["2 + 0.1*t", "2*cos(t)"]``. Text is parsed by a whitelist
over Python's :mod:`ast` into a static, hashable tuple tree that is evaluated with
:mod:`jax.numpy`; user text is never passed to ``eval``, ``exec`` or ``compile``.

Tree nodes: ``("num", value)``, ``("var", i)``, ``("neg", a)``, ``("bin", op, a, b)`` with
``op`` in ``+ - * / ** %``, ``("call", name, (a, ...))``.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from formationkit.errors import ScenarioError

MAX_LENGTH = 1000
"""Longest expression text accepted, in characters."""
MAX_DEPTH = 50
"""Deepest nesting accepted, of parentheses in the text and of nodes in the parsed tree."""


_UNARY = (
    "sin cos tan arcsin arccos arctan sinh cosh tanh arcsinh arccosh arctanh exp expm1 log log1p"
    " log2 log10 sqrt cbrt abs sign floor ceil"
)
_ALIASES = {"asin": "arcsin", "acos": "arccos", "atan": "arctan", "asinh": "arcsinh",
            "acosh": "arccosh", "atanh": "arctanh", "atan2": "arctan2", "min": "minimum",
            "max": "maximum"}  # fmt: skip
FUNCTIONS: dict[str, tuple] = {name: (getattr(jnp, name), 1) for name in _UNARY.split()}
FUNCTIONS |= {name: (getattr(jnp, name), 2) for name in ("arctan2", "hypot", "minimum", "maximum")}
FUNCTIONS |= {alias: FUNCTIONS[name] for alias, name in _ALIASES.items()}
FUNCTIONS["heaviside"] = (lambda x: jnp.heaviside(x, 0.5), 1)
"""Whitelisted functions, called by bare name: name -> (jnp function, number of arguments)."""

CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**", ast.Mod: "%"}
_JNP_BINOPS = {"+": jnp.add, "-": jnp.subtract, "*": jnp.multiply, "/": jnp.divide,
               "**": jnp.power, "%": jnp.mod}  # fmt: skip
_NODE_NAMES = {
    ast.Attribute: "attribute access", ast.Subscript: "subscript", ast.Lambda: "lambda",
    ast.IfExp: "conditional expression", ast.Compare: "comparison", ast.BoolOp: "boolean operator",
    ast.NamedExpr: "assignment expression (:=)", ast.Starred: "starred expression",
}  # fmt: skip


def _short(text: str, limit: int = 60) -> str:
    """One-line ``repr`` of ``text``, cut to about ``limit`` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


class _Parser:
    """Walk a Python ``ast`` of one expression into the static tuple tree, or refuse it."""

    def __init__(self, text: str, field: str | None, variables: tuple[str, ...]):
        self.text, self.field, self.variables = text, field, variables

    def fail(self, reason: str) -> ScenarioError:
        return ScenarioError(f"invalid expression {_short(self.text)}: {reason}", field=self.field)

    def piece(self, node: ast.AST) -> str:
        return _short(ast.get_source_segment(self.text, node) or type(node).__name__, 30)

    def walk(self, node: ast.AST, depth: int = 1) -> tuple:
        if depth > MAX_DEPTH:
            raise self.fail(f"nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            return self.constant(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            child = self.walk(node.operand, depth + 1)
            if isinstance(node.op, ast.UAdd):
                return child
            return ("num", -child[1]) if child[0] == "num" else ("neg", child)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            a, b = self.walk(node.left, depth + 1), self.walk(node.right, depth + 1)
            return ("bin", _BINOPS[type(node.op)], a, b)
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        if isinstance(node, (ast.UnaryOp, ast.BinOp)):
            raise self.fail(f"operator {type(node.op).__name__} is not allowed: {self.piece(node)}")
        kind = _NODE_NAMES.get(type(node), type(node).__name__)
        raise self.fail(f"{kind} is not allowed: {self.piece(node)}")

    def constant(self, node: ast.Constant) -> tuple:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(f"literal {self.piece(node)} is not a real number")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise self.fail(f"literal {self.piece(node)} is not finite in float64")
        return ("num", number)

    def name(self, node: ast.Name) -> tuple:
        if node.id in self.variables:
            return ("var", self.variables.index(node.id))
        if node.id in CONSTANTS:
            return ("num", CONSTANTS[node.id])
        if node.id in FUNCTIONS:
            raise self.fail(f"function '{node.id}' must be called, e.g. {node.id}(t)")
        allowed = ", ".join((*self.variables, *CONSTANTS))
        raise self.fail(f"unknown name '{node.id}' (allowed names: {allowed})")

    def call(self, node: ast.Call, depth: int) -> tuple:
        if not isinstance(node.func, ast.Name):
            raise self.fail(f"call of {self.piece(node.func)} is not allowed; call by bare name")
        name = node.func.id
        if name not in FUNCTIONS:
            raise self.fail(f"call of '{name}' is not allowed (not a whitelisted function)")
        if node.keywords:
            raise self.fail(f"keyword argument {self.piece(node.keywords[0])} not allowed")
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            raise self.fail(f"starred argument of {name} is not allowed")
        arity = FUNCTIONS[name][1]
        if len(node.args) != arity:
            s = "" if arity == 1 else "s"
            raise self.fail(f"{name} takes {arity} argument{s}, got {len(node.args)}")
        return ("call", name, tuple(self.walk(arg, depth + 1) for arg in node.args))


def _evaluate(node: tuple, values: tuple):
    """Evaluate a tuple tree with :mod:`jax.numpy` at the given variable values."""
    kind = node[0]
    if kind == "num":
        return node[1]
    if kind == "var":
        return values[node[1]]
    if kind == "neg":
        return -_evaluate(node[1], values)
    if kind == "bin":
        op, a, b = node[1], _evaluate(node[2], values), node[3]
        if op == "**" and b[0] == "num" and float(b[1]).is_integer() and abs(b[1]) <= 64:
            return jnp.power(a, int(b[1]))  # integer power: exact for negative bases
        return _JNP_BINOPS[op](a, _evaluate(b, values))
    function = FUNCTIONS[node[1]][0]
    return function(*(_evaluate(arg, values) for arg in node[2]))


class Expression(eqx.Module):
    """A parsed scalar expression of ``t`` (or of ``variables``), evaluated with ``jax.numpy``.

    The parsed tree is a static field: the module has no array leaves, works under
    ``jax.jit``, ``jax.vmap`` and ``jax.jacfwd``, and ``jit`` retraces only per distinct
    expression. Build it with :func:`parse_expression` or :meth:`Expression.constant`.
    """

    text: str = eqx.field(static=True)
    tree: tuple = eqx.field(static=True)
    variables: tuple[str, ...] = eqx.field(static=True, default=("t",))

    @classmethod
    def constant(cls, value: float, *, field: str | None = None) -> Expression:
        """The constant expression ``value`` (finite)."""
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ScenarioError(f"expected an expression or a number, got {value!r}", field=field)
        number = float(value)
        if not math.isfinite(number):
            raise ScenarioError(f"constant {value!r} is not finite", field=field)
        return cls(repr(number), ("num", number))

    def __call__(self, *values: ArrayLike) -> jax.Array:
        """Evaluate at ``values`` (one per variable; arrays broadcast), as float64."""
        if len(values) != len(self.variables):
            raise TypeError(f"expression of {self.variables} takes {len(self.variables)} values")
        values = tuple(jnp.asarray(v, dtype=jnp.float64) for v in values)
        shape = jnp.broadcast_shapes(*(v.shape for v in values))
        result = jnp.asarray(_evaluate(self.tree, values), dtype=jnp.float64)
        return jnp.broadcast_to(result, shape)

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"


def parse_expression(
    text: str, *, field: str | None = None, variables: Sequence[str] = ("t",)
) -> Expression:
    """Parse a scenario's expression text, e.g. ``"2*cos(t)"``, into an :class:`Expression`.

    Allowed: finite int/float literals, the ``variables``, ``pi`` and ``e``, unary ``+ -``,
    binary ``+ - * / ** %``, parentheses and calls by bare name of :data:`FUNCTIONS` with
    positional arguments. Anything else raises a one-line :class:`ScenarioError` naming
    ``field`` and the offending piece.

    Parameters
    ----------
    text:
        The expression; at most :data:`MAX_LENGTH` characters, nesting at most :data:`MAX_DEPTH`.
    field:
        Dotted path of the scenario field, for error messages (e.g. ``agents[1].reference[0]``).
    variables:
        Names of the arguments of the resulting expression, in call order.
    """
    variables = tuple(variables)
    if not isinstance(text, str):
        raise ScenarioError(f"expected an expression string, got {text!r}", field=field)
    source = text.strip()
    if not source:
        raise ScenarioError("empty expression", field=field)
    if len(source) > MAX_LENGTH:
        raise ScenarioError(
            f"expression of {len(source)} characters is longer than {MAX_LENGTH}", field=field
        )
    level = deepest = 0
    for char in source:
        level += (char in "([{") - (char in ")]}")
        deepest = max(deepest, level)
    parser = _Parser(source, field, variables)
    if deepest > MAX_DEPTH:
        raise parser.fail(f"parentheses nested deeper than {MAX_DEPTH} levels")
    try:
        module = ast.parse(source, mode="eval")
    except SyntaxError as error:
        where = f"column {error.offset}" if error.offset and error.offset >= 1 else "end of text"
        if "\n" in source and error.lineno:
            where = f"line {error.lineno}, {where}"
        raise parser.fail(f"syntax error at {where}: {error.msg}") from None
    except (ValueError, RecursionError, MemoryError) as error:
        raise parser.fail(f"cannot be parsed ({type(error).__name__})") from None
    return Expression(source, parser.walk(module.body), variables)


class Reference(eqx.Module):
    """A vector reference trajectory p*(t) in R^d, one :class:`Expression` per axis.

    ``p*(t) = (e_1(t), ..., e_d(t)) + offset``; the constant ``offset`` (an array leaf, zero
    by default) gives the virtual-leader form of eq. (3.2), see :func:`virtual_leader`.
    Derivatives of any order come from nested ``jax.jacfwd`` and ignore the offset.
    """

    components: tuple[Expression, ...]
    offset: jax.Array

    def __init__(self, components: Sequence[Expression], offset: ArrayLike | None = None):
        self.components = tuple(components)
        if not self.components or any(c.variables != ("t",) for c in self.components):
            raise ValueError("a Reference needs at least one Expression of the single variable t")
        self.offset = _offset(offset, len(self.components), None)

    @classmethod
    def from_strings(
        cls,
        components: Sequence[str | float],
        *,
        field: str | None = None,
        offset: ArrayLike | None = None,
    ) -> Reference:
        """Reference from one expression text or number per axis, e.g. Fig. 3.6's leader.

        ``Reference.from_strings(["2 + 0.1*t", "2*cos(t)"], field="agents[1].reference")``;
        component ``k`` reports errors as ``{field}[k]``.
        """
        if isinstance(components, str) or not isinstance(components, Sequence) or not components:
            raise ScenarioError(f"expected a non-empty list, got {components!r}", field=field)
        parts = []
        for k, item in enumerate(components):
            sub = f"{field}[{k}]" if field else f"[{k}]"
            parts.append(
                parse_expression(item, field=sub)
                if isinstance(item, str)
                else Expression.constant(item, field=sub)
            )
        return cls(parts, _offset(offset, len(parts), field))

    @property
    def dim(self) -> int:
        """Dimension d of the reference."""
        return len(self.components)

    def __call__(self, t: ArrayLike) -> jax.Array:
        """p*(t); shape ``t.shape + (d,)``, so a scalar ``t`` gives ``(d,)``."""
        return jnp.stack([c(t) for c in self.components], axis=-1) + self.offset

    def derivative(self, t: ArrayLike, k: int = 1) -> jax.Array:
        """The k-th derivative d^k p*/dt^k at scalar ``t`` (``jax.vmap`` for many), ``(d,)``."""
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"derivative order must be an int >= 0, got {k!r}")
        t = jnp.asarray(t, dtype=jnp.float64)
        if t.ndim != 0:
            raise ValueError(f"derivative needs a scalar t, got shape {t.shape}; use jax.vmap")
        function = self.__call__
        for _ in range(k):
            function = jax.jacfwd(function)
        return function(t)

    def velocity(self, t: ArrayLike) -> jax.Array:
        """dp*/dt at scalar ``t``, ``(d,)``."""
        return self.derivative(t, 1)

    def acceleration(self, t: ArrayLike) -> jax.Array:
        """d^2 p*/dt^2 at scalar ``t``, ``(d,)``."""
        return self.derivative(t, 2)


def _offset(offset, d: int, field: str | None) -> jax.Array:
    if offset is None:
        return jnp.zeros(d, dtype=jnp.float64)
    array = jnp.asarray(offset, dtype=jnp.float64)
    if array.shape != (d,):
        raise ScenarioError(f"offset must have shape ({d},), got {array.shape}", field=field)
    try:
        finite = bool(np.all(np.isfinite(np.asarray(array))))
    except jax.errors.TracerArrayConversionError:  # built inside a traced function
        finite = True
    if not finite:
        raise ScenarioError(f"offset must be finite, got {np.asarray(array).tolist()}", field=field)
    return array


def virtual_leader(leader: Reference, offset: ArrayLike, *, field: str | None = None) -> Reference:
    """Agent reference p_i*(t) = p_v*(t) + r_iv* about a virtual leader, eq. (3.2).

    ``leader`` is p_v*; ``offset`` is the constant desired relative position r_iv*, added to
    any offset ``leader`` already carries. Derivatives equal the leader's.
    """
    return Reference(leader.components, leader.offset + _offset(offset, leader.dim, field))


class ReferenceSet(eqx.Module):
    """References of the agents that have one, among N agents, evaluated at once.

    ``references[m]`` belongs to agent row ``index[m]`` (0-based rows of the ``(N, ...)``
    agent arrays; agent ``index[m] + 1`` in the thesis's numbering). Agents without a
    reference are absent: ``__call__`` gives ``(M, d)`` rows in ``index`` order,
    :meth:`dense` gives ``(N, d)`` with ``fill`` in absent rows and :attr:`mask` marks
    present ones. Build it with :func:`stack`.
    """

    references: tuple[Reference, ...]
    index: tuple[int, ...] = eqx.field(static=True)
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    @property
    def mask(self) -> np.ndarray:
        """``(N,)`` bool: True for agents that have a reference."""
        mask = np.zeros(self.n_agents, dtype=bool)
        mask[list(self.index)] = True
        return mask

    def derivative(self, t: ArrayLike, k: int = 0) -> jax.Array:
        """k-th derivatives of the present references at scalar ``t``, ``(M, d)``."""
        rows = [ref.derivative(t, k) for ref in self.references]
        return jnp.stack(rows) if rows else jnp.zeros((0, self.dim), dtype=jnp.float64)

    def __call__(self, t: ArrayLike) -> jax.Array:
        """p_i*(t) of the present agents at scalar ``t``, ``(M, d)``."""
        return self.derivative(t, 0)

    def velocity(self, t: ArrayLike) -> jax.Array:
        """dp_i*/dt of the present agents, ``(M, d)``."""
        return self.derivative(t, 1)

    def acceleration(self, t: ArrayLike) -> jax.Array:
        """d^2 p_i*/dt^2 of the present agents, ``(M, d)``."""
        return self.derivative(t, 2)

    def dense(self, t: ArrayLike, k: int = 0, fill: float = jnp.nan) -> jax.Array:
        """k-th derivatives for all N agents, ``(N, d)``, ``fill`` where there is no reference."""
        full = jnp.full((self.n_agents, self.dim), fill, dtype=jnp.float64)
        return full.at[jnp.asarray(self.index, dtype=int)].set(self.derivative(t, k))


def stack(
    references: Sequence[Reference | None], *, dim: int | None = None, field: str = "agents"
) -> ReferenceSet:
    """Gather N agents' references (``None`` for an agent without one) into a :class:`ReferenceSet`.

    All present references must share one dimension (``dim``, needed if none is present).
    A mismatch raises :class:`ScenarioError` naming ``{field}[i].reference``, i = 1..N.
    """
    index = tuple(i for i, ref in enumerate(references) if ref is not None)
    present = tuple(references[i] for i in index)
    for i in index:
        ref = references[i]
        if not isinstance(ref, Reference):
            raise ScenarioError(f"not a Reference: {ref!r}", field=f"{field}[{i + 1}]")
        want = dim if dim is not None else present[0].dim
        if ref.dim != want:
            raise ScenarioError(
                f"reference has {ref.dim} components, expected {want}",
                field=f"{field}[{i + 1}].reference",
            )
    if dim is None and not present:
        raise ValueError("stack of no references needs dim")
    return ReferenceSet(present, index, len(references), dim if dim is not None else present[0].dim)
