import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import linear_recurrence, resolve_mode
from complexndm_core.model.recurrence import mode_table

MODES = ["serial", "parallel", "fused"]
# jitted, so each test compiles once instead of dispatching every scan level eagerly
recurrence = jax.jit(linear_recurrence, static_argnames=("mode",))


def numpy_loop(lam, u, x0):
    """float64 reference: x_t = lam * x_{t-1} + u_t."""
    lam, u, x0 = (np.asarray(a, np.complex128) for a in (lam, u, x0))
    out = np.empty(u.shape[:-2] + (u.shape[-2] + 1, u.shape[-1]), np.complex128)
    out[..., 0, :] = x0
    for t in range(u.shape[-2]):
        out[..., t + 1, :] = lam * out[..., t, :] + u[..., t, :]
    return out


def random_problem(rng, batch, length, n, r=(0.5, 1.0)):
    lam = rng.uniform(*r, n) * np.exp(1j * rng.uniform(-np.pi, np.pi, n))
    u = rng.normal(size=batch + (length, n)) + 1j * rng.normal(size=batch + (length, n))
    x0 = rng.normal(size=batch + (n,)) + 1j * rng.normal(size=batch + (n,))
    return lam, u, x0


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("batch,length", [((), 1), ((3,), 37), ((2, 3), 129), ((2,), 2048)])
def test_matches_float64_numpy_loop(x64, mode, batch, length):
    rng = np.random.default_rng(length)
    lam, u, x0 = random_problem(rng, batch, length, 6, r=(0.9, 0.999))
    got = np.asarray(recurrence(jnp.asarray(lam), jnp.asarray(u), jnp.asarray(x0), mode=mode))
    want = numpy_loop(lam, u, x0)
    assert got.shape == batch + (length + 1, 6)
    assert np.array_equal(got[..., 0, :], x0)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


@pytest.mark.parametrize("mode", MODES)
def test_float32_close_to_reference(mode):
    rng = np.random.default_rng(1)
    lam, u, x0 = random_problem(rng, (4,), 300, 8, r=(0.9, 0.99))
    got = recurrence(jnp.asarray(lam, jnp.complex64), jnp.asarray(u, jnp.complex64),
                            jnp.asarray(x0, jnp.complex64), mode=mode)
    assert got.dtype == jnp.complex64
    want = numpy_loop(lam, u, x0)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-4 * np.abs(want).max())


@pytest.mark.parametrize("mode", MODES)
def test_gradient_matches_autodiff_of_reference(x64, mode):
    """The custom adjoint (reverse-time recurrence) equals differentiating the plain loop."""
    rng = np.random.default_rng(2)
    lam, u, x0 = (jnp.asarray(a) for a in random_problem(rng, (3,), 23, 5))
    w = jnp.asarray(rng.normal(size=(3, 24, 5)) + 1j * rng.normal(size=(3, 24, 5)))

    def loop(lam, u, x0):
        xs = [x0]
        for t in range(u.shape[-2]):
            xs.append(lam[None, :] * xs[-1] + u[:, t])
        return jnp.stack(xs, axis=1)

    def loss(fn):
        return lambda lam, u, x0: jnp.sum(jnp.real(w * fn(lam, u, x0))) + jnp.sum(jnp.abs(fn(lam, u, x0)) ** 2)

    want = jax.jit(jax.grad(loss(loop), argnums=(0, 1, 2)))(lam, u, x0)
    got = jax.jit(jax.grad(loss(lambda *a: linear_recurrence(*a, mode=mode)), argnums=(0, 1, 2)))(lam, u, x0)
    for g, w_ in zip(got, want):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w_), rtol=1e-9, atol=1e-9)


def test_modes_agree_and_auto_picks_by_platform():
    rng = np.random.default_rng(3)
    lam, u, x0 = (jnp.asarray(a, jnp.complex64) for a in random_problem(rng, (2,), 64, 4))
    a = recurrence(lam, u, x0, mode="serial")
    b = recurrence(lam, u, x0, mode="parallel")
    c = recurrence(lam, u, x0, mode="auto")
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4)
    assert resolve_mode("auto", platform="no-such-platform") == "parallel"
    table = mode_table()
    want_cpu = table["cpu"][(128, 1024)]["mode"] if (128, 1024) in table.get("cpu", {}) else "fused"
    assert resolve_mode("auto", 128, 1024, platform="cpu") == want_cpu
    if jax.default_backend() == "cpu" and want_cpu in ("serial", "fused"):
        np.testing.assert_array_equal(np.asarray(c), np.asarray(a))


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="mode"):
        resolve_mode("fast")


def test_auto_reads_the_nearest_measured_length_and_batch(monkeypatch):
    """A hand-made table: the entry nearest in log2 length plus log2 batch, ties to the larger; the
    reason names the entry and its times."""
    from complexndm_core.model import recurrence

    entry = lambda n, b, mode: {"length": n, "batch": b, "mode": mode, "step_ms": {mode: 1.0, "fused": 9.0}}
    table = {"gpu": {(128, 1024): entry(128, 1024, "serial"), (512, 1024): entry(512, 1024, "parallel"),
                     (128, 2): entry(128, 2, "fused")},
             "cpu": {(256, 16): entry(256, 16, "parallel")}}
    monkeypatch.setattr(recurrence, "mode_table", lambda: table)
    for length, batch, want in ((8, 1024, "serial"), (128, 1024, "serial"), (255, 1024, "serial"),
                                (256, 1024, "parallel"), (2048, 1024, "parallel"), (128, 2, "fused"),
                                (128, 16, "fused"), (128, 64, "serial"), (128, None, "serial")):
        assert resolve_mode("auto", length, batch, platform="gpu") == want, (length, batch)
    assert resolve_mode("auto", 1000, 2, platform="cpu") == "parallel"
    assert resolve_mode("auto", None, platform="gpu") == "parallel"      # no length: the platform's default
    assert resolve_mode("auto", 100, platform="tpu") == "parallel"       # no row: not a CPU
    mode, why = recurrence.mode_choice("auto", 100, 20, platform="cpu")
    assert mode == "parallel" and "L = 256, batch 16" in why and "parallel 1" in why
    assert recurrence.mode_choice("serial", 100, 20)[1] == "serial as set"
    monkeypatch.setattr(recurrence, "mode_table", lambda: {})
    assert resolve_mode("auto", 100, platform="cpu") == "fused"


def test_the_pair_scan_takes_only_a_concrete_mode():
    """``auto`` is resolved once, where a path starts; the pair scan refuses it (or a misspelling)
    instead of running some mode silently, and runs a concrete one as the float64 loop does."""
    from complexndm_core.model.recurrence import CONCRETE_MODES, scan_pairs

    rng = np.random.default_rng(3)
    lam, u, x0 = random_problem(rng, (2,), 6, 3)
    lr, li = np.real(lam)[None], np.imag(lam)[None]
    us = np.moveaxis(u, -2, 0)
    args = [jnp.asarray(a, jnp.float32) for a in (lr, li, np.real(us), np.imag(us), np.real(x0), np.imag(x0))]
    for mode in ("auto", "fast"):
        with pytest.raises(ValueError, match="concrete mode"):
            scan_pairs(mode, *args)
    want = numpy_loop(lam, u, x0)[..., 1:, :]
    for mode in CONCRETE_MODES:
        xr, xi = scan_pairs(mode, *args)
        got = np.moveaxis(np.asarray(xr) + 1j * np.asarray(xi), 0, -2)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
