"""Implicit DAE (pymoca) → explicit ODE  ẋ = f(t, x, u, p),  z = h(t, x, u, p).

pymoca delivers residuals ``F(t, ẋ, x, z, u, p) = 0`` with as many
equations as unknowns ``w = [ẋ; z]``.  Solving all of ``F`` for ``w`` at once
fails as soon as one relation is not affine in *all* unknowns taken together
(``der(n) = (K*u - n)/T`` with ``T`` algebraic), even though every single
relation is easy.  So (see ``fmus/README.md``):

1. check the structural rank of ∂F/∂w; short rank means an unbalanced or
   high-index model, and the unknowns/equations involved are named;
2. block-triangularise ∂F/∂w (Dulmage–Mendelsohn, ``Sparsity.btf()``);
3. solve the blocks in dependency order, each exactly, which requires it to
   be affine in its own unknowns (a block that is not is named; write that
   relation explicitly in the model).

Parameters bound to expressions of other parameters (``V0 = A*L``) are
substituted symbolically into the equations, so only independent
parameters reach the FMU and setting one there changes everything that
depends on it.  Everything is expanded to casadi SX, which makes the block
Jacobians and substitutions cheap and the generated C code flat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ilc.errors import ModelicaError


@dataclass(frozen=True)
class ExplicitOde:
    """An explicit ODE with named variables, ready for FMU export.

    ``ode[i]`` is the time derivative of ``states[i]``; ``algebraics`` maps
    every remaining Modelica variable (flattened name) to its expression;
    all expressions are in ``time``, ``x``, ``u`` and ``p`` only.
    """

    time: ca.SX
    states: list[str]
    x: ca.SX
    x0: list[float]
    inputs: list[str]
    u: ca.SX
    u0: list[float]
    parameters: list[str]
    p: ca.SX
    p0: list[float]
    ode: ca.SX
    algebraics: dict[str, ca.SX]
    outputs: list[str]
    #: dependent parameter → its expression in the independent ones, for the record
    parameter_expressions: dict[str, str] = field(default_factory=dict)


def _names(variables) -> list[str]:
    return [v.symbol.name() for v in variables]


def _is_given(value) -> bool:
    """Whether pymoca's attribute was written in the source (not its default)."""
    from pymoca.backends.casadi.model import _DefaultValue

    return not isinstance(value, _DefaultValue)


def _scalar(value, name: str) -> float:
    """A numeric attribute as float; an expression in variables is refused by name."""
    try:
        return float(ca.evalf(value)) if isinstance(value, (ca.MX, ca.SX)) else float(value)
    except RuntimeError as exc:  # evalf on an expression with free symbols
        raise ModelicaError(f"attribute of '{name}' is {value}, expected a number here") from exc


def _mx_symbols(model) -> list[ca.MX]:
    groups = [model.states, model.der_states, model.alg_states, model.inputs,
              model.parameters, model.constants]
    return [model.time] + [v.symbol for g in groups for v in g]


def sx_symbols(model) -> dict[str, ca.SX]:
    """One SX symbol per pymoca symbol, by name; shared by every expansion."""
    return {s.name(): ca.SX.sym(s.name()) for s in _mx_symbols(model)}


def _to_sx(model, exprs: list, sym: dict[str, ca.SX]) -> ca.SX:
    """Expand MX expressions over the model's symbols into SX over ``sym``."""
    mx_syms = _mx_symbols(model)
    exprs = [ca.MX(e) for e in exprs]
    fun = ca.Function("pymoca_residual", mx_syms, [ca.vertcat(*exprs)] if exprs else [ca.MX(0, 1)],
                      {"allow_free": True})
    if fun.has_free():
        raise ModelicaError(f"the equations use undeclared symbols {fun.free_mx()}; "
                            "declare them in the model")
    return fun.expand()(*[sym[s.name()] for s in mx_syms])


def _resolve_parameters(model, sym: dict[str, ca.SX]):
    """Split parameters into independent (numeric value) and dependent (expression).

    Returns (independent names, their values, SX substitution lists
    (symbols, expressions) that eliminate dependents and constants).
    """
    values = _to_sx(model, [ca.MX(p.value) if isinstance(p.value, ca.MX) else ca.MX(
        np.nan if p.value is None else float(p.value)) for p in model.parameters]
                          + [ca.MX(c.value) if isinstance(c.value, ca.MX) else ca.MX(float(c.value))
                             for c in model.constants], sym)
    names = _names(model.parameters) + _names(model.constants)
    exprs = {n: values[i] for i, n in enumerate(names)}
    consts = set(_names(model.constants))
    independent, p0 = [], []
    for v in model.parameters:
        n = v.symbol.name()
        e = exprs[n]
        if e.is_constant():
            val = float(ca.evalf(e))
            if np.isnan(val):
                if _is_given(v.start):
                    val = _scalar(v.start, n)
                else:
                    raise ModelicaError(f"parameter '{n}' has neither a value nor a start value; "
                                        f"give it one, e.g. parameter Real {n.split('.')[-1]} = 1")
            independent.append(n)
            p0.append(val)
    dependent = [n for n in names if n not in independent]
    # Substitute dependents into each other until only independents remain.
    dep_syms = [sym[n] for n in dependent]
    dep_vals = [exprs[n] for n in dependent]
    if dep_syms:
        all_dep = ca.vertcat(*dep_syms)
        for _ in range(len(dependent) + 1):
            dep_vals = ca.substitute(dep_vals, dep_syms, dep_vals)
            if not any(ca.depends_on(e, all_dep) for e in dep_vals):
                break
        else:
            cyc = [n for n, e in zip(dependent, dep_vals) if ca.depends_on(e, all_dep)]
            raise ModelicaError(f"parameters {cyc} are bound to each other in a cycle; "
                                "break the cycle by giving one a numeric value")
    # Constants become numbers right away (they are not tunable).
    dep_vals = [ca.SX(float(ca.evalf(v))) if n in consts and v.is_constant() else v
                for n, v in zip(dependent, dep_vals)]
    return independent, p0, dep_syms, dep_vals, dict(zip(dependent, map(str, dep_vals)))


def _matching(sp: ca.Sparsity) -> tuple[list[int], list[int]]:
    """Maximum bipartite matching of rows (equations) to columns (unknowns).

    Simple augmenting paths; models here have at most a few hundred
    unknowns.  Returns (row_of_col, col_of_row), -1 where unmatched.
    """
    m, n = sp.size1(), sp.size2()
    rows, cols = sp.get_triplet()
    adj: list[list[int]] = [[] for _ in range(m)]
    for r, c in zip(rows, cols):
        adj[r].append(c)
    row_of_col, col_of_row = [-1] * n, [-1] * m

    def augment(r, seen):
        for c in adj[r]:
            if c in seen:
                continue
            seen.add(c)
            if row_of_col[c] < 0 or augment(row_of_col[c], seen):
                row_of_col[c], col_of_row[r] = r, c
                return True
        return False

    for r in range(m):
        augment(r, set())
    return row_of_col, col_of_row



def _alternating_closure(match: list[int], neighbours: list[list[int]], back: list[int]) -> set[int]:
    """Nodes reachable from the unmatched ones (``match[i] < 0``) by alternating paths.

    From node ``i`` to each of its ``neighbours[i]`` on the other side, then
    back along the matching (``back``) to the node matched with it.
    """
    reached = {i for i, m in enumerate(match) if m < 0}
    stack = list(reached)
    while stack:
        i = stack.pop()
        for j in neighbours[i]:
            i2 = back[j]
            if i2 >= 0 and i2 not in reached:
                reached.add(i2)
                stack.append(i2)
    return reached

def _structural_diagnosis(sp: ca.Sparsity, unknowns: list[str], equations: list[str]) -> str:
    """Name the under- and over-determined parts of a structurally singular system.

    Dulmage–Mendelsohn coarse decomposition by alternating paths: unknowns
    reachable from an unmatched unknown are under-determined; equations
    reachable from an unmatched equation are over-determined.
    """
    row_of_col, col_of_row = _matching(sp)
    rows, cols = sp.get_triplet()
    eqs_of_col: list[list[int]] = [[] for _ in range(sp.size2())]
    cols_of_row: list[list[int]] = [[] for _ in range(sp.size1())]
    for r, c in zip(rows, cols):
        eqs_of_col[c].append(r)
        cols_of_row[r].append(c)
    # unknown c -> any equation using c -> its matched unknown, and the same with
    # equations and unknowns exchanged
    under = _alternating_closure(row_of_col, eqs_of_col, col_of_row)
    over = _alternating_closure(col_of_row, cols_of_row, row_of_col)
    parts = []
    if under:
        parts.append("unknowns not determined by any equation (too few equations, or a "
                     "high-index constraint): " + ", ".join(unknowns[c] for c in sorted(under)))
    if over:
        parts.append("equations with no unknown left to solve for (too many equations, or "
                     "a constraint between states): "
                     + "; ".join(equations[r] for r in sorted(over)))
    return "\n  * ".join([""] + parts)


def _block_order(sp: ca.Sparsity, blocks: list[tuple[list[int], list[int]]]) -> list[int]:
    """Blocks sorted so that each uses only unknowns of itself or earlier blocks."""
    block_of_col = {}
    for b, (_, cols) in enumerate(blocks):
        for c in cols:
            block_of_col[c] = b
    rows, cols = sp.get_triplet()
    block_of_row = {r: b for b, (rs, _) in enumerate(blocks) for r in rs}
    deps: list[set[int]] = [set() for _ in blocks]
    for r, c in zip(rows, cols):
        if block_of_row[r] != block_of_col[c]:
            deps[block_of_row[r]].add(block_of_col[c])
    order, done = [], set()
    while len(order) < len(blocks):
        ready = [b for b in range(len(blocks)) if b not in done and deps[b] <= done]
        if not ready:  # cannot happen for a true block triangular form
            raise ModelicaError("internal: block dependency cycle after btf()")
        for b in ready:
            order.append(b)
            done.add(b)
    return order


def _carry_over_lost_starts(model, sym, x_names, x0, x_given, alg_exprs, p_names, p0,
                            number) -> None:
    """Move a ``start`` written on a variable that did not become a state onto the state.

    pymoca picks the variable under ``der()`` as the state; a start written
    on an alias or scaled copy of it (``v = x; der(v) = ...`` with
    ``x(start=1)``) is otherwise lost without a word.  When the variable is
    affine in exactly one state that has no start of its own (and does not
    depend on inputs or time), the start is carried over exactly:
    ``x0 = (start - b)/a`` for ``z = a*x + b``.  Otherwise a start with
    ``fixed=true`` fails the export naming the variable; a start without
    ``fixed`` is only an iteration guess in Modelica and needs none here.
    """
    p = ca.vertcat(*[sym[n] for n in p_names]) if p_names else ca.SX(0, 1)
    varying = ca.vertcat(sym["time"], *[sym[n] for n in _names(model.inputs)])
    for v in model.alg_states:
        if not (_is_given(v.start) or v.fixed):
            continue
        name = v.symbol.name()
        e = alg_exprs[name]
        start = number(v.start, name) if _is_given(v.start) else 0.0
        deps = [i for i, n in enumerate(x_names) if ca.depends_on(e, sym[n])]
        if len(deps) == 1 and not x_given[deps[0]] and not ca.depends_on(e, varying):
            xi = sym[x_names[deps[0]]]
            slope = ca.jacobian(e, xi)
            if not ca.depends_on(slope, xi):
                b, a = ca.Function("lost_start", [xi, p], [e, slope])(0, ca.DM(p0))
                if float(a) != 0.0:
                    x0[deps[0]] = (start - float(b)) / float(a)
                    x_given[deps[0]] = True
                    continue
        if v.fixed:
            chosen = ", ".join(x_names[i] for i in deps) or "no state"
            raise ModelicaError(
                f"variable '{name}' has start={start} with fixed=true, but it did not become a "
                f"state (pymoca chose the variable under der(); '{name}' depends on: {chosen}), "
                f"so its start value would be lost; put start/fixed=true on the variable under "
                f"der() instead")


def to_explicit(model) -> ExplicitOde:
    """Turn a pymoca model into an :class:`ExplicitOde` (see the module docstring)."""
    if model.delay_states:
        raise ModelicaError("delay() is not supported by the FMU exporter")
    sym = sx_symbols(model)
    residuals = _to_sx(model, list(model.equations), sym)
    eq_text = [str(e) for e in model.equations]
    x_names, dx_names = _names(model.states), _names(model.der_states)
    z_names, u_names = _names(model.alg_states), _names(model.inputs)
    w_names = dx_names + z_names
    w = ca.vertcat(*[sym[n] for n in w_names]) if w_names else ca.SX(0, 1)

    p_names, p0, dep_syms, dep_vals, dep_text = _resolve_parameters(model, sym)
    if dep_syms:
        residuals = ca.substitute(residuals, ca.vertcat(*dep_syms), ca.vertcat(*dep_vals))

    n_eq, n_w = residuals.numel(), w.numel()
    jac = ca.jacobian(residuals, w) if n_w else ca.SX(n_eq, 0)
    sp = jac.sparsity()
    if n_eq != n_w or ca.sprank(sp) < n_w:
        raise ModelicaError(
            f"the model is structurally singular: {n_eq} equations for {n_w} unknowns "
            f"(derivatives and algebraic variables), structural rank of dF/d[der(x); z] is "
            f"{ca.sprank(sp)}; the model is unbalanced or of index > 1"
            + _structural_diagnosis(sp, w_names, eq_text))

    nb, rowperm, colperm, rowblock, colblock, _, _ = sp.btf()
    blocks = [([rowperm[k] for k in range(rowblock[b], rowblock[b + 1])],
               [colperm[k] for k in range(colblock[b], colblock[b + 1])]) for b in range(nb)]
    known_syms: list[ca.SX] = []
    known_vals: list[ca.SX] = []
    solution: dict[int, ca.SX] = {}
    for b in _block_order(sp, blocks):
        rows, cols = blocks[b]
        fb = ca.vertcat(*[residuals[r] for r in rows])
        if known_syms:
            fb = ca.substitute(fb, ca.vertcat(*known_syms), ca.vertcat(*known_vals))
        wb = ca.vertcat(*[w[c] for c in cols])
        jb = ca.jacobian(fb, wb)
        if ca.depends_on(jb, wb):
            raise ModelicaError(
                "equation block not affine in its unknowns "
                f"{[w_names[c] for c in cols]} (equations: "
                f"{'; '.join(eq_text[r] for r in rows)}); the exporter solves each block "
                "exactly and has no Newton solver: write this relation explicitly, "
                "e.g. solved for one of the unknowns")
        rhs = -ca.substitute(fb, wb, ca.SX.zeros(wb.shape))
        sol = rhs / jb if len(cols) == 1 else ca.solve(jb, rhs)
        sol = ca.simplify(sol) if len(cols) == 1 else sol
        for k, c in enumerate(cols):
            solution[c] = sol[k]
            known_syms.append(w[c])
            known_vals.append(sol[k])

    ode = ca.vertcat(*[solution[i] for i in range(len(dx_names))]) if dx_names else ca.SX(0, 1)
    alg = {n: solution[len(dx_names) + i] for i, n in enumerate(z_names)}

    # Start values may be parameter expressions: evaluate with the default
    # parameters (the FMU lets the caller set the state itself).
    p_sx = ca.vertcat(*[sym[n] for n in p_names]) if p_names else ca.SX(0, 1)

    def number(value, name):
        if isinstance(value, ca.MX):
            e = _to_sx(model, [value], sym)
            if dep_syms:
                e = ca.substitute(e, ca.vertcat(*dep_syms), ca.vertcat(*dep_vals))
            e = ca.substitute(e, p_sx, ca.DM(p0))
            if not e.is_constant():
                raise ModelicaError(f"start value of '{name}' ({value}) depends on variables, "
                                    "not only on parameters; give a parameter expression")
            return float(ca.evalf(e))
        return float(value)

    x0 = [number(v.start, v.symbol.name()) for v in model.states]
    x_given = [_is_given(v.start) or bool(v.fixed) for v in model.states]
    _carry_over_lost_starts(model, sym, x_names, x0, x_given, alg, p_names, p0, number)
    u0 = [number(v.start, v.symbol.name()) for v in model.inputs]

    return ExplicitOde(
        time=sym["time"] if "time" in sym else ca.SX.sym("time"),
        states=x_names, x=ca.vertcat(*[sym[n] for n in x_names]) if x_names else ca.SX(0, 1),
        x0=x0,
        inputs=u_names, u=ca.vertcat(*[sym[n] for n in u_names]) if u_names else ca.SX(0, 1),
        u0=u0,
        parameters=p_names, p=p_sx, p0=p0,
        ode=ode, algebraics=alg, outputs=list(dict.fromkeys(model.outputs)),
        parameter_expressions=dep_text,
    )
