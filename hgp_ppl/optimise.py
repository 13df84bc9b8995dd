"""The one L-BFGS driver of the trainers: SciPy's L-BFGS-B on a JAX objective.

Both the H-GPLVM (:mod:`hgp_ppl.training`) and the GPDM (:mod:`hgp_ppl.gpdm`)
train with :func:`minimise`: the objective and its gradient come from one
jitted float64 JAX function of the flat parameter vector, SciPy does the
L-BFGS steps on the host.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def minimise(
    value_and_grad,
    x0,
    *,
    iterations: int,
    tolerance: float | None = None,
    gtol: float | None = None,
    maxcor: int | None = None,
    record_initial: bool = False,
    progress: bool = False,
    desc: str = "L-BFGS",
    chunk: int = 25,
    callback=None,
    name_for_errors: str = "training",
    hint: str = "",
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Minimise ``value_and_grad`` (flat float64 vector -> (objective, gradient),
    jitted by the caller) from ``x0`` with at most ``iterations`` L-BFGS-B steps.

    ``tolerance``, ``gtol`` and ``maxcor`` are L-BFGS-B's ``ftol``, ``gtol`` and
    ``maxcor``; left None, SciPy's defaults apply (they are not passed at all).
    Returns ``(x, history, converged)``: the final vector, the objective after
    every iteration (led by the objective at ``x0`` when ``record_initial``),
    and whether SciPy reports success before the iteration limit.

    ``callback(iteration, objective)`` runs every ``chunk`` iterations, when the
    progress bar (``progress``, titled ``desc``) also shows the objective.  A
    non-finite objective, or a non-finite final vector, raises
    :class:`FloatingPointError` naming ``name_for_errors``, followed by ``hint``.
    """
    import scipy.optimize
    from tqdm.auto import tqdm

    done = 0  # completed iterations

    def fun(x):
        with jax.enable_x64(True):
            v, g = value_and_grad(jnp.asarray(x))
        v = float(v)
        if not np.isfinite(v):
            raise FloatingPointError(f"{name_for_errors} diverged (objective {v}) after {done} iterations{hint}")
        return v, np.asarray(g, dtype=np.float64)

    history: list[float] = []
    bar = tqdm(total=iterations, desc=desc, unit="it", disable=not progress)

    def on_iteration(intermediate_result):
        nonlocal done
        done += 1
        history.append(float(intermediate_result.fun))
        bar.update(1)
        if done % chunk == 0:
            bar.set_postfix(objective=f"{history[-1]:.6g}")
            if callback is not None:
                callback(done, history[-1])

    # Only the options a caller sets are passed: the others keep SciPy's defaults,
    # whatever they are in the installed version.
    options = {"maxiter": iterations}
    for key, value in (("ftol", tolerance), ("gtol", gtol), ("maxcor", maxcor)):
        if value is not None:
            options[key] = value
    x0 = np.asarray(x0, dtype=np.float64)
    try:
        if record_initial:
            history.append(fun(x0)[0])
        result = scipy.optimize.minimize(fun, x0, jac=True, method="L-BFGS-B", callback=on_iteration,
                                         options=options)
    finally:
        bar.close()
    if not np.all(np.isfinite(result.x)):
        raise FloatingPointError(f"{name_for_errors} diverged (non-finite parameters){hint}")
    converged = bool(result.success) and result.nit < iterations
    return result.x, np.asarray(history), converged
