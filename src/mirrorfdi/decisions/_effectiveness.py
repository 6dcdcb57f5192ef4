r"""Actuator effectiveness from the fault estimate over a trailing window.

A loss of effectiveness makes $f_{a,i} = (\eta_i - 1)u_i$, so over the window
$(t_k - T, t_k]$ (the last $T / \Delta t$ samples) the least-squares effectiveness is

$$\hat\eta_i(t_k) = 1 + \frac{\sum_j \hat f_{a,i}(t_j)\,u_i(t_j)}{\sum_j u_i(t_j)^2}.$$

The window is causal: at $t_k$ it uses samples up to $t_k$ only.

Optionally both $u$ and $\hat f_a$ are first averaged over a short trailing interval
(``smooth``). Why: a fault estimator follows the input only within its bandwidth, so with
measurement noise in the loop $\hat f_a \approx (\eta - 1)\,\bar u$ where $\bar u$ is
the slow part of $u$, and the ratio above tends to
$(\eta - 1)\,\sum \bar u^2 / \sum u^2$: the noise power in $u$ pulls $\hat\eta$ towards 1
(errors in the variables). Averaged over an interval the estimator does follow, both
signals carry the same slow $u$, and a constant loss is again recovered whichever way the
estimator represents it.
"""

import numpy as np
from jaxtyping import Float

from .._core.errors import ShapeError


def _trailing(a, n: int, mean: bool = False):
    """Sum (or mean) of each column over the last ``n`` samples up to each sample (fewer at
    the start)."""
    c = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(a, axis=0)])
    start = np.maximum(np.arange(1, len(a) + 1) - n, 0)
    total = c[1:] - c[start]
    return total / (np.arange(1, len(a) + 1) - start)[:, None] if mean else total


def _prepared(t, signals, window, smooth):
    """``t`` and the (N, m) ``signals`` checked, the signals after the trailing mean over
    ``smooth``, and the window in samples."""
    t = np.asarray(t, dtype=float)
    signals = [np.asarray(a, dtype=float) for a in signals]
    if (
        t.ndim != 1
        or any(a.shape != signals[0].shape for a in signals)
        or (signals[0].shape[:1] != t.shape)
    ):
        raise ShapeError(
            f"expected t (N,), u and fa_hat (N, m) alike; got {t.shape}, "
            + ", ".join(str(a.shape) for a in signals)
            + "."
        )
    if len(t) < 2:
        return t, signals, 1
    dt = (t[-1] - t[0]) / (len(t) - 1)
    if not window >= dt:
        raise ValueError(f"window must be at least one sample ({dt:g} s), got {window!r} s.")
    if not 0.0 <= smooth <= window:
        raise ValueError(f"smooth must lie in [0, window = {window:g}] s, got {smooth!r} s.")
    k = int(round(smooth / dt))
    if k > 1:
        signals = [_trailing(a, k, mean=True) for a in signals]
    return t, signals, int(round(window / dt))


def effectiveness(
    t: Float[np.ndarray, " N"],
    u: Float[np.ndarray, "N m"],
    fa_hat: Float[np.ndarray, "N m"],
    *,
    window: float,
    smooth: float = 0.0,
    min_energy: float = 1e-6,
    min_excitation: float = 0.0,
) -> Float[np.ndarray, "N m"]:
    r"""$\hat\eta$ (N, m) at each sample, over a trailing ``window`` (s).

    Until a full window has elapsed the available samples are used. ``smooth`` (s, 0: none,
    the plain ratio) is the trailing interval over which u and fa_hat are averaged first,
    also causal. The ratio is not used, and the last used value is held (1 before the first
    one), where a channel's input energy in the window is below ``min_energy`` times its
    largest window energy so far (the ratio is meaningless), or where the input's RMS over
    the window (what `excitation` returns) is below ``min_excitation`` (units of u; 0: no
    such bound). Why the second: an error $e$ in $\hat f_a$ moves $\hat\eta$ by about
    $e / u_{rms}$, so on a barely used channel a small leak of another fault into its
    estimate reads as a large change of effectiveness, while a true loss there changes the
    delivered input by at most $(1 - \eta)\,u_{rms}$.
    """
    if not min_excitation >= 0.0:
        raise ValueError(f"min_excitation must be >= 0 (units of u), got {min_excitation!r}.")
    t, (u, fa_hat), n = _prepared(t, (u, fa_hat), window, smooth)
    if len(t) < 2:
        return np.ones_like(u)
    num, energy = _trailing(fa_hat * u, n), _trailing(u * u, n)
    valid = energy > min_energy * np.maximum.accumulate(energy, axis=0)  # causal, too
    if min_excitation > 0.0:  # the window's mean of u^2, as `excitation` squares it
        count = np.minimum(np.arange(1, len(t) + 1), n)[:, None]
        valid &= energy / count >= min_excitation**2
    ratio = np.where(valid, num / np.where(valid, energy, 1.0), np.nan)
    # hold the last meaningful value over the gaps (and 0, i.e. eta = 1, before any)
    index = np.where(valid, np.arange(len(t))[:, None], -1)
    last = np.maximum.accumulate(index, axis=0)
    held = np.take_along_axis(np.nan_to_num(ratio), np.maximum(last, 0), axis=0)
    return 1.0 + np.where(last >= 0, held, 0.0)


def excitation(
    t: Float[np.ndarray, " N"],
    u: Float[np.ndarray, "N m"],
    *,
    window: float,
    smooth: float = 0.0,
) -> Float[np.ndarray, "N m"]:
    r"""The input's RMS over the trailing window (N, m; units of u), after the same mean over
    ``smooth`` as `effectiveness`: $\sqrt{\sum_j \bar u_i(t_j)^2 / n}$ over the $n$
    samples of the window, what the ratio of `effectiveness` divides by. A loss of
    effectiveness changes the torque by $(1 - \eta)$ times this, so where it is small the
    ratio has little to go on.
    """
    t, (u,), n = _prepared(t, (u,), window, smooth)
    if len(t) < 2:
        return np.abs(u)
    return np.sqrt(_trailing(u * u, n, mean=True))
