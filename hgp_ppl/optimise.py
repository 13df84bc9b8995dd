"""The one L-BFGS of the trainers, compiled whole by JAX.

Both the H-GPLVM (:mod:`hgp_ppl.training`) and the GPDM (:mod:`hgp_ppl.gpdm`)
train with :func:`minimise`.  The optimiser runs inside one compiled
``lax.while_loop`` in float64: no Python, and no round trip to the host, per
iteration.  It follows SciPy's L-BFGS-B (what the trainers used before; its
unconstrained case, since no parameter is bounded) step by step, so that a
model trains as it did, up to rounding:

- the direction is the L-BFGS quasi-Newton step with the last ``memory``
  (s, y) pairs and the initial inverse Hessian ``(s'y / y'y) I`` of the newest
  pair; the first direction is the steepest descent ``-g``;
- the step length comes from the Moré–Thuente line search (MINPACK-2's
  ``dcsrch``, below) with L-BFGS-B's settings: sufficient decrease 1e-3,
  curvature 0.9, at most 20 evaluations; the first trial step is ``1 / ‖d‖``
  on the first iteration and 1 afterwards;
- a pair with too little curvature (``s'y <= ε · (-g's)``) is not stored; a
  failed line search forgets the memory and retries along ``-g``, and ends
  the run (not converged) only when that fails too;
- it stops after ``iterations`` iterations, or when the largest gradient
  component is at most ``gtol``, or on SciPy's relative-reduction rule
  ``(f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= tolerance``.

What differs from SciPy is rounding: the direction comes from the two-loop
recursion rather than L-BFGS-B's compact matrices, so over hundreds of
iterations of a problem that has not converged the path drifts, as it does
between two machines.

The compiled loop runs at most ``chunk`` iterations per call, and is called
until it stops; between calls, on the host, the progress bar moves and
``callback`` runs.  The chunk function is compiled ahead of time, so
compilation and fitting are timed apart (:class:`~hgp_ppl.state.FitStats`).
While it runs, OpenBLAS is held to one thread (:func:`one_blas_thread`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import time
from collections import OrderedDict
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .state import FitStats

#: SciPy's L-BFGS-B defaults: what a trainer gets for an option it leaves None.
SCIPY_FTOL = 1e7 * float(np.finfo(float).eps)  # factr 1e7
SCIPY_GTOL = 1e-5
SCIPY_MEMORY = 10

#: Why the loop stopped (``_State.status``); RUNNING while it has not.
RUNNING, FTOL, GTOL, MAX_ITERATIONS, LINE_SEARCH_FAILED, NON_FINITE = range(6)

_EPS = float(np.finfo(float).eps)
_MAX_STEP = 1e10  # L-BFGS-B's bound on the step when no variable is bounded
_LS_FTOL, _LS_GTOL, _LS_XTOL = 1e-3, 0.9, 0.1  # L-BFGS-B's line-search settings
_LS_EVALUATIONS = 20  # L-BFGS-B's maxls


class Minimum(NamedTuple):
    """What :func:`minimise` returns."""

    x: np.ndarray  # the final parameter vector
    history: np.ndarray  # the objective after every iteration (led by the start with record_initial)
    stats: FitStats  # iterations, final objective, timings, converged


# ---------------------------------------------------------------- the line search


class _Search(NamedTuple):
    """The Moré–Thuente search's memory (``dcsrch``'s ``isave``/``dsave``)."""

    brackt: jax.Array
    stage: jax.Array
    finit: jax.Array
    ginit: jax.Array
    gtest: jax.Array
    stx: jax.Array
    fx: jax.Array
    gx: jax.Array
    sty: jax.Array
    fy: jax.Array
    gy: jax.Array
    stmin: jax.Array
    stmax: jax.Array
    width: jax.Array
    width1: jax.Array


def _search_start(stp, f, g) -> _Search:
    """``dcsrch`` with task START: ``f``, ``g`` are the objective and the
    directional derivative at step 0, ``stp`` the first trial step."""
    z = jnp.zeros_like(f)
    width = jnp.asarray(_MAX_STEP, f.dtype)
    return _Search(jnp.bool_(False), jnp.int32(1), f, g, _LS_FTOL * g, z, f, g, z, f, g, z, stp + 4.0 * stp,
                   width, width / 0.5)


def _dcstep(stx, fx, dx, sty, fy, dy, stp, fp, dp, brackt, stpmin, stpmax):
    """MINPACK-2's ``dcstep``: the safeguarded cubic/quadratic trial step and
    the updated interval.  Its four cases are computed alike and selected."""
    sgnd = dp * (dx / jnp.abs(dx))
    theta = 3.0 * (fx - fp) / (stp - stx) + dx + dp
    s = jnp.maximum(jnp.maximum(jnp.abs(theta), jnp.abs(dx)), jnp.abs(dp))
    disc = (theta / s) ** 2 - (dx / s) * (dp / s)
    stpq_secant = stp + (dp / (dp - dx)) * (stx - stp)

    # Case 1: a higher function value; the minimum is bracketed.
    gamma = s * jnp.sqrt(disc)
    gamma = jnp.where(stp < stx, -gamma, gamma)
    r = ((gamma - dx) + theta) / (((gamma - dx) + gamma) + dp)
    stpc = stx + r * (stp - stx)
    stpq = stx + ((dx / ((fx - fp) / (stp - stx) + dx)) / 2.0) * (stp - stx)
    stpf1 = jnp.where(jnp.abs(stpc - stx) < jnp.abs(stpq - stx), stpc, stpc + (stpq - stpc) / 2.0)

    # Case 2: a lower value, derivatives of opposite sign; bracketed.
    gamma = s * jnp.sqrt(disc)
    gamma = jnp.where(stp > stx, -gamma, gamma)
    r = ((gamma - dp) + theta) / (((gamma - dp) + gamma) + dx)
    stpc = stp + r * (stx - stp)
    stpf2 = jnp.where(jnp.abs(stpc - stp) > jnp.abs(stpq_secant - stp), stpc, stpq_secant)

    # Case 3: a lower value, same sign, the derivative's magnitude decreases.
    gamma = s * jnp.sqrt(jnp.maximum(0.0, disc))
    gamma = jnp.where(stp > stx, -gamma, gamma)
    r = ((gamma - dp) + theta) / ((gamma + (dx - dp)) + gamma)
    stpc = jnp.where((r < 0) & (gamma != 0), stp + r * (stx - stp), jnp.where(stp > stx, stpmax, stpmin))
    closer = jnp.where(jnp.abs(stpc - stp) < jnp.abs(stpq_secant - stp), stpc, stpq_secant)
    limit = stp + 0.66 * (sty - stp)
    bracketed = jnp.where(stp > stx, jnp.minimum(limit, closer), jnp.maximum(limit, closer))
    farther = jnp.where(jnp.abs(stpc - stp) > jnp.abs(stpq_secant - stp), stpc, stpq_secant)
    stpf3 = jnp.where(brackt, bracketed, jnp.maximum(stpmin, jnp.minimum(stpmax, farther)))

    # Case 4: a lower value, same sign, the derivative does not decrease.
    theta4 = 3.0 * (fp - fy) / (sty - stp) + dy + dp
    s4 = jnp.maximum(jnp.maximum(jnp.abs(theta4), jnp.abs(dy)), jnp.abs(dp))
    gamma = s4 * jnp.sqrt((theta4 / s4) ** 2 - (dy / s4) * (dp / s4))
    gamma = jnp.where(stp > sty, -gamma, gamma)
    r = ((gamma - dp) + theta4) / (((gamma - dp) + gamma) + dy)
    stpf4 = jnp.where(brackt, stp + r * (sty - stp), jnp.where(stp > stx, stpmax, stpmin))

    case1, case2 = fp > fx, sgnd < 0.0
    case3 = jnp.abs(dp) < jnp.abs(dx)
    stpf = jnp.where(case1, stpf1, jnp.where(case2, stpf2, jnp.where(case3, stpf3, stpf4)))
    brackt = brackt | case1 | case2
    # The new interval: stx keeps the lowest value seen; sty moves to stp in
    # case 1, to the old stx in case 2.
    sty, fy, dy = (jnp.where(case1, stp, jnp.where(case2, stx, sty)),
                   jnp.where(case1, fp, jnp.where(case2, fx, fy)),
                   jnp.where(case1, dp, jnp.where(case2, dx, dy)))
    stx, fx, dx = jnp.where(case1, stx, stp), jnp.where(case1, fx, fp), jnp.where(case1, dx, dp)
    return stx, fx, dx, sty, fy, dy, stpf, brackt


def _search_step(ls: _Search, stp, f, g):
    """One call of ``dcsrch`` after an evaluation at ``stp`` (objective ``f``,
    directional derivative ``g``): ``(next trial step, search, done)``, done
    when the strong Wolfe conditions hold or no progress is possible (both end
    the search at ``stp``, as in L-BFGS-B)."""
    ftest = ls.finit + stp * ls.gtest
    stage = jnp.where((ls.stage == 1) & (f <= ftest) & (g >= 0), 2, ls.stage)
    warn = ((ls.brackt & ((stp <= ls.stmin) | (stp >= ls.stmax)))
            | (ls.brackt & (ls.stmax - ls.stmin <= _LS_XTOL * ls.stmax))
            | ((stp == _MAX_STEP) & (f <= ftest) & (g <= ls.gtest))
            | ((stp == 0.0) & ((f > ftest) | (g >= ls.gtest))))
    converged = (f <= ftest) & (jnp.abs(g) <= _LS_GTOL * -ls.ginit)
    done = warn | converged

    # In the first stage, with a lower but not sufficiently lower value, the
    # step is chosen on the modified function psi(stp) = f - stp * gtest.
    modified = (stage == 1) & (f <= ls.fx) & (f > ftest)
    shift = jnp.where(modified, ls.gtest, 0.0)
    stx, fx, gx, sty, fy, gy, stp_new, brackt = _dcstep(
        ls.stx, ls.fx - ls.stx * shift, ls.gx - shift, ls.sty, ls.fy - ls.sty * shift, ls.gy - shift,
        stp, f - stp * shift, g - shift, ls.brackt, ls.stmin, ls.stmax)
    fx, fy, gx, gy = fx + stx * shift, fy + sty * shift, gx + shift, gy + shift

    # Bisect when the interval does not shrink fast enough.
    bisect = brackt & (jnp.abs(sty - stx) >= 0.66 * ls.width1)
    stp_new = jnp.where(bisect, stx + 0.5 * (sty - stx), stp_new)
    width1 = jnp.where(brackt, ls.width, ls.width1)
    width = jnp.where(brackt, jnp.abs(sty - stx), ls.width)
    stmin = jnp.where(brackt, jnp.minimum(stx, sty), stp_new + 1.1 * (stp_new - stx))
    stmax = jnp.where(brackt, jnp.maximum(stx, sty), stp_new + 4.0 * (stp_new - stx))
    stp_new = jnp.clip(stp_new, 0.0, _MAX_STEP)
    stuck = brackt & ((stp_new <= stmin) | (stp_new >= stmax) | (stmax - stmin <= _LS_XTOL * stmax))
    stp_new = jnp.where(stuck, stx, stp_new)

    new = _Search(brackt, stage, ls.finit, ls.ginit, ls.gtest, stx, fx, gx, sty, fy, gy, stmin, stmax,
                  width, width1)
    # Once done, the search's memory no longer matters; keep it unchanged.
    new = jax.tree.map(lambda a, b: jnp.where(done, a, b), ls._replace(stage=stage), new)
    return jnp.where(done, stp, stp_new), new, done


# ---------------------------------------------------------------- L-BFGS


class _State(NamedTuple):
    """The loop's carry between iterations and between chunks."""

    x: jax.Array
    f: jax.Array
    g: jax.Array
    S: jax.Array  # (memory, n) steps s = x_{k+1} - x_k, a ring buffer
    Y: jax.Array  # (memory, n) gradient changes y = g_{k+1} - g_k
    rho: jax.Array  # (memory,) 1 / s'y
    theta: jax.Array  # y's / s'y of the newest pair: the initial Hessian is theta I
    head: jax.Array  # ring-buffer slot of the newest pair
    col: jax.Array  # number of stored pairs
    k: jax.Array  # iterations done
    max_iter: jax.Array
    status: jax.Array
    started: jax.Array  # False until the objective at x0 has been evaluated
    f0: jax.Array  # the objective at x0


def _initial_state(x0: np.ndarray, memory: int, iterations: int) -> _State:
    # Built in NumPy and put on the device: no small compilations.
    n, f64, i32 = x0.shape[0], np.float64, np.int32
    zero = np.zeros((), f64)
    state = _State(x0, zero, np.zeros(n, f64), np.zeros((memory, n), f64), np.zeros((memory, n), f64),
                   np.zeros(memory, f64), np.ones((), f64), i32(memory - 1), i32(0), i32(0), i32(iterations),
                   i32(RUNNING), np.bool_(False), zero)
    return jax.device_put(state)


def _direction(st: _State, memory: int):
    """``-H g`` by the two-loop recursion over the stored pairs (none: ``-g``)."""

    def newest_first(j, carry):
        q, alpha = carry
        i = (st.head - j) % memory
        a = jnp.where(j < st.col, st.rho[i] * jnp.dot(st.S[i], q), 0.0)
        return q - a * st.Y[i], alpha.at[i].set(a)

    q, alpha = jax.lax.fori_loop(0, memory, newest_first, (st.g, jnp.zeros(memory, st.g.dtype)))

    def oldest_first(j, r):
        age = memory - 1 - j
        i = (st.head - age) % memory
        b = jnp.where(age < st.col, st.rho[i] * jnp.dot(st.Y[i], r), 0.0)
        return r + (alpha[i] - b) * st.S[i]

    return -jax.lax.fori_loop(0, memory, oldest_first, q / st.theta)


def _iteration(fun, args, st: _State, *, memory: int, tol: float, gtol: float) -> _State:
    """One L-BFGS iteration; the first call instead evaluates the objective at x0
    (through the same call site, so the objective is compiled once)."""
    init = ~st.started
    # As in L-BFGS-B: the trial point at step 1 is z = x + d, and the line search
    # runs along z - x (d up to rounding).
    z = st.x + jnp.where(init, 0.0, _direction(st, memory))
    d = z - st.x
    gd0 = jnp.dot(st.g, d)
    stp0 = jnp.where(init | (st.k > 0), 1.0, jnp.minimum(1.0 / jnp.sqrt(jnp.dot(d, d)), _MAX_STEP))
    ascent = ~init & ~(gd0 < 0.0)  # not a descent direction: no line search

    def evaluate(c):
        stp, search, n = c[:3]
        xt = jnp.where(stp == 1.0, z, st.x + stp * d)
        ft, gt = fun(xt, *args)
        gdt = jnp.dot(gt, d)
        bad = ~jnp.isfinite(ft) | ~jnp.all(jnp.isfinite(gt))
        stp_next, search, done = _search_step(search, stp, ft, gdt)
        done = done | init  # at x0 the one evaluation is all that is wanted
        failed = ~done & (n + 1 >= _LS_EVALUATIONS)
        return stp_next, search, n + 1, stp, xt, ft, gt, gdt, done, failed, bad

    def searching(c):
        done, failed, bad = c[-3:]
        return ~done & ~failed & ~bad

    no = jnp.asarray(False)
    start = (stp0, _search_start(stp0, st.f, gd0), jnp.asarray(0, jnp.int32), stp0, st.x, st.f, st.g, gd0,
             no, ascent, no)
    *_, stp, xt, ft, gt, gdt, _, failed, bad = jax.lax.while_loop(searching, evaluate, start)

    accepted = ~init & ~bad & ~failed
    restart = ~init & ~bad & failed & (st.col > 0)  # forget the memory, retry along -g
    k = st.k + accepted.astype(st.k.dtype)
    gmax = jnp.max(jnp.abs(gt))
    small_reduction = (st.f - ft) <= tol * jnp.maximum(jnp.maximum(jnp.abs(st.f), jnp.abs(ft)), 1.0)
    # SciPy checks the iteration limit before the convergence tests.
    status = jnp.select(
        [bad, init & (gmax <= gtol), init, restart, failed, k >= st.max_iter, gmax <= gtol, small_reduction],
        [NON_FINITE, GTOL, RUNNING, RUNNING, LINE_SEARCH_FAILED, MAX_ITERATIONS, GTOL, FTOL],
        RUNNING,
    ).astype(st.status.dtype)

    # The new pair, as L-BFGS-B forms it: s = stp d, and s'y from the line
    # search's directional derivatives; one with too little curvature is skipped.
    y = gt - st.g
    s = jnp.where(stp == 1.0, d, stp * d)
    sy = jnp.where(stp == 1.0, gdt - gd0, (gdt - gd0) * stp)
    curvature = jnp.where(stp == 1.0, -gd0, -gd0 * stp)
    update = accepted & (status == RUNNING) & ~(sy <= _EPS * curvature)
    head = jnp.where(update, (st.head + 1) % memory, st.head)
    keep = lambda new, old: jnp.where(update, new, old)
    S, Y = keep(st.S.at[head].set(s), st.S), keep(st.Y.at[head].set(y), st.Y)
    rho = keep(st.rho.at[head].set(1.0 / sy), st.rho)
    theta = jnp.where(restart, 1.0, keep(jnp.dot(y, y) / sy, st.theta))
    col = jnp.where(restart, 0, keep(jnp.minimum(st.col + 1, memory), st.col))

    moved = accepted | init
    x, g = jnp.where(moved, xt, st.x), jnp.where(moved, gt, st.g)
    f = jnp.where(moved | bad, ft, st.f)  # a non-finite value is kept for the error message
    return _State(x, f, g, S, Y, rho, theta, head, col.astype(st.col.dtype), k, st.max_iter, status,
                  st.started | init, jnp.where(init, ft, st.f0))


def _chunk_function(fun, *, chunk: int, memory: int, tol: float, gtol: float):
    """``(state, args) -> (state, objectives)``: at most ``chunk`` more iterations,
    and the objective after each (NaN past the last)."""

    def run(state: _State, args):
        k_start = state.k

        def body(c):
            before, fs = c
            st = _iteration(fun, args, before, memory=memory, tol=tol, gtol=gtol)
            i = jnp.maximum(st.k - k_start - 1, 0)  # the first call and restarts complete no iteration
            return st, fs.at[i].set(jnp.where(st.k > before.k, st.f, fs[i]))

        def going(c):
            st, _ = c
            return (st.status == RUNNING) & (st.k - k_start < chunk) & (~st.started | (st.k < st.max_iter))

        return jax.lax.while_loop(going, body, (state, jnp.full(chunk, jnp.nan, state.f.dtype)))

    return run


# ---------------------------------------------------------------- compiling


_COMPILED: OrderedDict = OrderedDict()  # (objective, options, shapes) -> compiled chunk function
_COMPILED_KEEP = 8
# - XLA's older CPU fusion code generator compiles the trainers' loop in about
#   60% of the time of the newer one, and runs it as fast (§5.1 model, 2-core
#   machine: 4.7 vs 7.2 CPU seconds to compile, 0.62 vs 0.67 s to run).
# - The optimisation level is pinned at XLA's default, 3, whatever $XLA_FLAGS
#   says (the hgp-ppl command sets 1, for faster compilation): the rounding of
#   the compiled loop, and over hundreds of iterations the trained model, depend
#   on it (the §5.1 fit ends at -8758.99 at level 3, -8767.53 at 1 or 2), so a
#   model is the same from the command line and from Python, and the model cache,
#   keyed by the code and not the flags, holds what the code trains.  It costs
#   about 0.3 s of compilation.
_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 3}


def _compiled_chunk(fun, state: _State, args, *, cache_key=None, on_compile=None, **options):
    """The chunk function compiled for these argument shapes, and the seconds
    compiling took (0 when an earlier fit of the same objective and shapes
    compiled it: the GPDMs of activities of equal length share one).  The
    objective is ``fun`` itself, or whatever ``cache_key`` names."""
    leaves, treedef = jax.tree.flatten(args)
    key = (fun if cache_key is None else cache_key, tuple(sorted(options.items())), state.x.shape, treedef,
           tuple((np.shape(v), jnp.result_type(v)) for v in leaves))
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        return _COMPILED[key], 0.0
    if on_compile is not None:
        on_compile()
    start = time.perf_counter()
    lowered = jax.jit(_chunk_function(fun, **options)).lower(state, args)
    try:
        compiled = lowered.compile(compiler_options=_COMPILER_OPTIONS)
    except RuntimeError as err:  # an XLA without these options: its defaults
        if "option" not in str(err):
            raise
        compiled = lowered.compile()
    seconds = time.perf_counter() - start
    _COMPILED[key] = compiled
    while len(_COMPILED) > _COMPILED_KEEP:
        _COMPILED.popitem(last=False)
    return compiled, seconds


def _openblas_thread_controls() -> list:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process
    (Linux; elsewhere none).  JAX's CPU linear algebra (Cholesky, triangular
    solves) calls SciPy's OpenBLAS."""
    import scipy.linalg.cython_lapack  # noqa: F401  (loads the OpenBLAS that JAX uses)

    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.rsplit("/", 1)[-1].lower()}
    except OSError:
        return []
    controls = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        except (OSError, AttributeError):
            continue
        for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                          ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                          ("openblas_get_num_threads", "openblas_set_num_threads")):
            if hasattr(lib, get) and hasattr(lib, set_):
                getter, setter = getattr(lib, get), getattr(lib, set_)
                getter.restype, setter.argtypes = ctypes.c_int, [ctypes.c_int]
                controls.append((getter, setter))
                break
    return controls


@contextlib.contextmanager
def one_blas_thread():
    """OpenBLAS on one thread inside the block, as it was after.

    The trainers' matrices are small (one node's N x N kernel matrix, N the
    number of training frames): there, OpenBLAS's threads cost far more than
    they bring.  Measured on a busy 2-core machine, an 80 x 80 triangular solve
    with 80 right-hand sides took about 1 to 11 ms threaded and 0.1 ms on one
    thread, which made the §5.1 objective 10x slower.  Where the thread count
    cannot be set (no OpenBLAS, another platform), nothing changes."""
    saved = [(getter(), setter) for getter, setter in _openblas_thread_controls()]
    for _, setter in saved:
        setter(1)
    try:
        yield
    finally:
        for threads, setter in saved:
            setter(threads)


# ---------------------------------------------------------------- the driver


def minimise(
    fun,
    x0,
    *,
    args=(),
    iterations: int,
    tolerance: float | None = None,
    gtol: float | None = None,
    memory: int | None = None,
    record_initial: bool = False,
    progress: bool = False,
    desc: str = "L-BFGS",
    chunk: int = 25,
    callback=None,
    name_for_errors: str = "training",
    hint: str = "",
    cache_key=None,
) -> Minimum:
    """Minimise ``fun`` from ``x0`` with at most ``iterations`` L-BFGS iterations.

    ``fun(x, *args) -> (objective, gradient)`` is a JAX function of the flat
    float64 vector ``x`` (traced inside the compiled loop; ``args`` are passed
    as arguments, not baked in as constants).  ``tolerance``, ``gtol`` and
    ``memory`` are L-BFGS-B's ``ftol``, ``gtol`` and ``maxcor``; left None they
    are SciPy's defaults (:data:`SCIPY_FTOL`, :data:`SCIPY_GTOL`,
    :data:`SCIPY_MEMORY`).  Returns a :class:`Minimum`: the final vector, the
    objective after every iteration (led by the objective at ``x0`` when
    ``record_initial``) and the :class:`~hgp_ppl.state.FitStats`, whose
    ``converged`` is true only when a tolerance stopped the run before the
    iteration limit.

    The loop runs ``chunk`` iterations per compiled call; after each call the
    progress (``progress``, a :class:`~hgp_ppl.progress.Stage` labelled ``desc``:
    a "compiling" line, then a bar or plain lines) moves and ``callback(iteration,
    objective)`` runs: at iterations ``chunk``, ``2 chunk``, ..., and at the last
    one when that is not a multiple of ``chunk``.  ``fit_seconds`` counts the
    compiled calls only (not compilation, the bar or the callback).  A
    non-finite objective or gradient, or a non-finite final vector, raises
    :class:`FloatingPointError` naming ``name_for_errors``, followed by ``hint``.

    The compiled loop is kept (a few, the latest) and reused by a later call
    with the same ``fun``, options and argument shapes, or with an equal
    ``cache_key``: a hashable name for ``fun``'s computation, for a caller that
    builds a new but equivalent ``fun`` each time.
    """
    from .progress import Stage

    if chunk < 1:
        raise ValueError(f"minimise: chunk must be at least 1, got {chunk}")
    memory = SCIPY_MEMORY if memory is None else int(memory)
    gtol = SCIPY_GTOL if gtol is None else float(gtol)
    tolerance = SCIPY_FTOL if tolerance is None else float(tolerance)
    # SciPy hands ftol to L-BFGS-B as factr = ftol / eps, which multiplies it back.
    tol = (tolerance / _EPS) * _EPS
    history: list[float] = []
    done, fit_seconds = 0, 0.0
    bar = Stage(desc, total=iterations, unit="it", enabled=bool(progress))
    try:
        with jax.enable_x64(True), one_blas_thread():
            state = _initial_state(np.asarray(x0, dtype=np.float64), memory, max(int(iterations), 0))
            args = jax.device_put(args)
            compiled, compile_seconds = _compiled_chunk(fun, state, args, cache_key=cache_key, chunk=int(chunk),
                                                        memory=memory, tol=tol, gtol=gtol, on_compile=bar.compiling)
            while True:
                start = time.perf_counter()
                state, fs = compiled(state, args)
                k, status, f, f0, fs = jax.device_get((state.k, state.status, state.f, state.f0, fs))
                fit_seconds += time.perf_counter() - start
                k, status, f = int(k), int(status), float(f)
                if record_initial and not history and status != NON_FINITE:
                    history.append(float(f0))
                history.extend(float(v) for v in fs[: k - done])
                if status == NON_FINITE:
                    what = f"objective {f}" if not np.isfinite(f) else f"non-finite gradient at objective {f}"
                    raise FloatingPointError(f"{name_for_errors} diverged ({what}) after {k} iterations{hint}")
                if k > done:
                    bar.update(k - done, postfix=f"objective {f:.6g}")
                    done = k
                    if callback is not None:
                        callback(k, f)
                if status != RUNNING or k >= iterations:
                    break
            x = np.asarray(state.x, dtype=np.float64)
    finally:
        bar.close()
    if not np.all(np.isfinite(x)):
        raise FloatingPointError(f"{name_for_errors} diverged (non-finite parameters){hint}")
    stats = FitStats(iterations=done, objective=f, fit_seconds=fit_seconds, compile_seconds=compile_seconds,
                     converged=status in (FTOL, GTOL))
    return Minimum(x, np.asarray(history, dtype=np.float64), stats)
