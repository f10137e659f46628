import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import Config
from complexndm_core.model.losses import inference_loss, smooth_l1, smoothness_loss, total_loss
from complexndm_core.model.network import apply_model, count_params, init_params

TINY = Config(n_state=6, prediction_length=3, estimation_length=11, hidden_size=5, n_inputs=10)


def test_paper_model_has_8032_parameters():
    assert count_params(init_params(jax.random.key(0), Config())) == 8032


def test_every_trainable_leaf_is_real():
    for leaf in jax.tree_util.tree_leaves(init_params(jax.random.key(0), Config())):
        assert not jnp.iscomplexobj(leaf)


def numpy_model(p, y_past, u):
    """float64 NumPy forward pass written from the paper's equations."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), p)

    def mlp(q, x):
        h = x
        for layer in q["hidden"]:
            z = h @ layer["w"] + layer["b"]
            h = z / (1 + np.exp(-z))
        o = q["out"]
        lin = x @ (q["lin"]["w_re"] + 1j * q["lin"]["w_im"]) if "lin" in q else 0.0     # Config.f0_linear
        return h @ o["w_re"] + o["b_re"] + 1j * (h @ o["w_im"] + o["b_im"]) + lin

    lam = np.exp(-np.exp(p["v_log"]) + 1j * np.exp(p["theta_log"]))
    lam = np.concatenate([lam, np.conj(lam)])
    x = mlp(p["f0"], y_past)
    bu = mlp(p["fu"], u) * ((1.0 - lam) if "steady" in p["fu"] else 1.0)      # Config.steady_fu
    states = [x]
    for t in range(u.shape[-2]):
        x = lam * x + bu[..., t, :]
        states.append(x)
    states = np.stack(states, axis=-2)
    c = p["C"]["w_re"] + 1j * p["C"]["w_im"]
    return np.real(states[..., 1:, :] @ c), states


@pytest.mark.parametrize("mode", ["serial", "parallel"])
def test_forward_matches_numpy(x64, mode):
    rng = np.random.default_rng(0)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(3), TINY))
    y_past = rng.normal(size=(4, 12))
    u = rng.normal(size=(4, 11, 10))
    y, states = jax.jit(lambda *a: apply_model(*a, TINY, mode=mode))(p, jnp.asarray(y_past), jnp.asarray(u))
    y_ref, s_ref = numpy_model(p, y_past, u)
    assert y.shape == (4, 11, 4) and states.shape == (4, 12, 6)
    np.testing.assert_allclose(np.asarray(y), y_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(states), s_ref, rtol=1e-10, atol=1e-12)


def test_smooth_l1_matches_definition():
    x = np.linspace(-3, 3, 61)
    want = np.where(np.abs(x) < 1, 0.5 * x ** 2, np.abs(x) - 0.5)
    np.testing.assert_allclose(np.asarray(smooth_l1(jnp.asarray(x, jnp.float32))), want, atol=1e-6)


def test_inference_loss_sums_targets_and_averages_batch_and_time():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 5, 4)), rng.normal(size=(3, 5, 4))
    d = a - b
    want = np.mean(np.sum(np.where(np.abs(d) < 1, 0.5 * d ** 2, np.abs(d) - 0.5), axis=-1))
    assert float(inference_loss(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))) == pytest.approx(want, rel=1e-5)


def test_smoothness_loss_matches_definition_and_has_finite_gradient(x64):
    rng = np.random.default_rng(2)
    s = rng.normal(size=(2, 7, 3)) * 2 + 1j * rng.normal(size=(2, 7, 3)) * 2
    s[:, 3] = s[:, 2]                       # coinciding states: |d| = 0
    d = np.abs(np.diff(s, axis=1))
    want = np.mean(np.where(d < 1, 0.5 * d ** 2, d - 0.5))
    assert float(smoothness_loss(jnp.asarray(s))) == pytest.approx(want, rel=1e-12)
    g = jax.grad(lambda z: smoothness_loss(z))(jnp.asarray(s))
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("q", [0.0, 0.1, 0.7])
def test_total_loss_gradient_is_the_papers_combination(x64, q):
    """grad(l_total) = grad(l_inf) + Q * (l_inf / l_smth) * grad(l_smth): the ratio is detached."""
    rng = np.random.default_rng(3)
    cfg = TINY.replace(smooth_q=q)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(4), cfg))
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 12), (5, 11, 10), (5, 11, 4)])

    def parts(p):
        y_hat, states = apply_model(p, y_past, u, cfg, mode="serial")
        return inference_loss(y_hat, y), smoothness_loss(states)

    def total(p):
        return total_loss(*parts(p), cfg.smooth_q)

    l_inf, l_smth = jax.jit(parts)(p)
    g_tot = jax.jit(jax.grad(total))(p)
    g_inf = jax.jit(jax.grad(lambda p: parts(p)[0]))(p)
    g_smth = jax.jit(jax.grad(lambda p: parts(p)[1]))(p)
    want = jax.tree_util.tree_map(lambda a, b: a + q * (l_inf / l_smth) * b, g_inf, g_smth)
    for a, b in zip(jax.tree_util.tree_leaves(g_tot), jax.tree_util.tree_leaves(want)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)
    assert float(total(p)) == pytest.approx(float(l_inf * (1 + q)), rel=1e-12)


def test_config_defaults_are_table_iv():
    c = Config()
    assert (c.estimation_length, c.prediction_length, c.hidden_size, c.hidden_layers) == (128, 8, 32, 2)
    assert (c.batch_size, c.epochs, c.r_min, c.r_max, c.smooth_q) == (1024, 300, 0.9, 1.0, 0.1)
    assert c.max_phase == pytest.approx(0.1 * math.pi)
    assert (c.init_lr, c.peak_lr, c.end_lr, c.warmup_frac) == (1e-7, 2e-4, 1e-7, 0.1)
    assert c.dt_s == 4.0
    assert c.short_epochs == 0 and c.eigen_lr_scale == 1.0 and c.scale_fu_init is False   # the paper's training
    assert Config(estimation_length=4).short_length == 8      # unused while short_epochs is 0


def test_config_round_trips_through_json():
    c = Config(r_min=0.5, max_phase=1.0, test_profiles=(65,))
    assert Config.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    for start, weights in (("project", "persistence"), ("offset", "persistence"), ("offset", "persistence_sqrt")):
        c = Config(exact_start=start, loss_weights=weights)
        assert Config.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    assert (Config().exact_start, Config().loss_weights) == ("off", "equal")     # the paper's model and loss


@pytest.mark.parametrize("kw,name", [
    (dict(n_state=31), "n_state"), (dict(n_state=0), "n_state"), (dict(r_min=0.9, r_max=0.9), "r_min"),
    (dict(r_max=1.5), "r_max"), (dict(max_phase=0.0), "max_phase"), (dict(smooth_q=-1.0), "smooth_q"),
    (dict(batch_size=0), "batch_size"), (dict(mode="fast"), "mode"), (dict(peak_lr=0.0), "peak_lr"),
    (dict(warmup_frac=1.0), "warmup_frac"), (dict(val_profiles=(65,)), "val_profiles"),
    (dict(epochs=2, short_epochs=2), "short_epochs"), (dict(short_epochs=-1), "short_epochs"),
    (dict(short_epochs=1, short_length=129), "short_length"), (dict(short_length=0), "short_length"),
    (dict(exact_start="on"), "exact_start"), (dict(exact_start=True), "exact_start"),
    (dict(loss_weights="kelvin"), "loss_weights"), (dict(loss_weights=None), "loss_weights")])
def test_config_rejects_bad_values_naming_the_field(kw, name):
    with pytest.raises(ValueError, match=name):
        Config(**kw)


def test_config_from_dict_rejects_unknown_fields():
    with pytest.raises(ValueError, match="unknown config field"):
        Config.from_dict({"n_stat": 4})


def test_pairs_smoothness_equals_complex_smoothness(x64):
    from complexndm_core.model.losses import smoothness_loss_pairs

    rng = np.random.default_rng(5)
    s = rng.normal(size=(3, 9, 4)) * 1.5 + 1j * rng.normal(size=(3, 9, 4)) * 1.5
    x0 = (jnp.asarray(s[:, 0].real), jnp.asarray(s[:, 0].imag))
    xs_tm = np.moveaxis(s[:, 1:], 1, 0)
    xs = (jnp.asarray(xs_tm.real), jnp.asarray(xs_tm.imag))
    assert float(smoothness_loss_pairs(x0, xs)) == pytest.approx(float(smoothness_loss(jnp.asarray(s))), rel=1e-12)


def test_literal_forward_matches_numpy_and_every_mode(x64):
    from complexndm_core.model.network import literal_forward

    rng = np.random.default_rng(1)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(4), TINY))
    y_past, u = jnp.asarray(rng.normal(size=(3, 12))), jnp.asarray(rng.normal(size=(3, 11, 10)))
    y, states = jax.jit(literal_forward)(p, y_past, u)
    y_ref, s_ref = numpy_model(p, np.asarray(y_past), np.asarray(u))
    np.testing.assert_allclose(np.asarray(y), y_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(states), s_ref, rtol=1e-10, atol=1e-12)
    for mode in ("serial", "parallel"):
        y_m, s_m = jax.jit(lambda *a: apply_model(*a, TINY, mode=mode))(p, y_past, u)
        np.testing.assert_allclose(np.asarray(y_m), np.asarray(y), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(s_m), np.asarray(states), rtol=1e-10, atol=1e-12)


def test_fused_losses_equal_the_literal_models(x64):
    from complexndm_core.model.network import fused_losses, literal_forward

    rng = np.random.default_rng(2)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(5), TINY))
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 12), (5, 11, 10), (5, 11, 4)])
    y_hat, states = literal_forward(p, y_past, u)
    want = (inference_loss(y_hat, y), smoothness_loss(states))
    got = jax.jit(fused_losses)(p, y_past, u, y)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12)


@pytest.mark.parametrize("q", [0.0, 0.3])
def test_eq9_with_a_traced_q_is_the_python_q_loss_and_gradient(x64, q):
    l_inf, l_smth = jnp.float64(0.7), jnp.float64(0.2)
    for f in (lambda a, b: total_loss(a, b, q), lambda a, b: total_loss(a, b, jnp.float64(q))):
        assert float(jax.jit(f)(l_inf, l_smth)) == pytest.approx(0.7 + q * 0.7)
        ga, gb = jax.grad(f, argnums=(0, 1))(l_inf, l_smth)
        assert (float(ga), float(gb)) == pytest.approx((1.0, q * 0.7 / 0.2))


@pytest.mark.parametrize("length", [12, 11])   # blocks of 4, and of 1 for an odd length
def test_fused_losses_equal_the_unfused_path(x64, length):
    from complexndm_core.model.losses import smoothness_loss_pairs
    from complexndm_core.model.network import forward_pairs, fused_losses

    rng = np.random.default_rng(6)
    cfg = TINY.replace(estimation_length=length)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(8), cfg))
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 12), (5, length, 10), (5, length, 4)])

    def unfused(p):
        y_hat, x0, xs = forward_pairs(p, y_past, u, "serial")
        return inference_loss(y_hat, y), smoothness_loss_pairs(x0, xs)

    a, b = jax.jit(unfused)(p), jax.jit(fused_losses)(p, y_past, u, y)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    ga = jax.jit(jax.grad(lambda p: total_loss(*unfused(p), 0.1)))(p)
    gb = jax.jit(jax.grad(lambda p: total_loss(*fused_losses(p, y_past, u, y), 0.1)))(p)
    for x, z in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=1e-9, atol=1e-12)


def test_scaled_fu_init_divides_each_state_by_its_ring_factor():
    a = init_params(jax.random.key(9), Config())
    b = init_params(jax.random.key(9), Config(scale_fu_init=True))
    lam = np.exp(-np.exp(np.float64(a["v_log"])) + 1j * np.exp(np.float64(a["theta_log"])))
    gamma = np.sqrt(1 - np.abs(np.concatenate([lam, lam.conj()])) ** 2)
    np.testing.assert_allclose(np.asarray(b["fu"]["out"]["w_re"]), np.asarray(a["fu"]["out"]["w_re"]) * gamma,
                               rtol=2e-4, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(b["f0"]["out"]["w_re"]), np.asarray(a["f0"]["out"]["w_re"]))
    assert count_params(b) == 8032


# --------------------------------------------------------------------------- the exact start (not in the paper)

def numpy_start_model(p, y_past, u, start):
    """float64 NumPy forward pass with ``exact_start``, from its definition: ``project`` moves
    ``x_0`` by ``(y_0 - Re(C x_0)) G^-1 conj(C)^T``, ``G = Re(C^H C)``; ``offset`` reads out
    ``y_0 + Re(C (x_t - x_0))``."""
    q = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), p)
    c = q["C"]["w_re"] + 1j * q["C"]["w_im"]
    y0 = y_past[..., -c.shape[1]:]
    if start == "project":
        _, states = numpy_model(p, y_past, u[..., :0, :])
        x0 = states[..., 0, :]
        r = y0 - np.real(x0 @ c)
        x0 = x0 + (r @ np.linalg.inv(np.real(np.conj(c).T @ c))) @ np.conj(c).T
        lam = np.exp(-np.exp(q["v_log"]) + 1j * np.exp(q["theta_log"]))
        lam = np.concatenate([lam, np.conj(lam)])
        _, free = numpy_model({**p, "f0": jax.tree_util.tree_map(np.zeros_like, p["f0"])}, y_past, u)
        states = free + (lam[None, None, :] ** np.arange(u.shape[-2] + 1)[None, :, None]) * x0[:, None, :]
        return np.real(states[..., 1:, :] @ c), states
    y, states = numpy_model(p, y_past, u)
    if start == "offset":
        y = y0[:, None, :] + np.real((states[..., 1:, :] - states[..., :1, :]) @ c)
    return y, states


@pytest.mark.parametrize("start", ["project", "offset"])
def test_exact_starts_match_numpy_in_every_form_and_mode(x64, start):
    from complexndm_core.model.network import literal_forward

    rng = np.random.default_rng(11)
    cfg = TINY.replace(exact_start=start)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(6), cfg))
    y_past, u = rng.normal(size=(4, 12)), rng.normal(size=(4, 11, 10))
    y_ref, s_ref = numpy_start_model(p, y_past, u, start)
    y_lit, s_lit = jax.jit(lambda *a: literal_forward(*a, start))(p, jnp.asarray(y_past), jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(y_lit), y_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(s_lit), s_ref, rtol=1e-9, atol=1e-11)
    for mode in ("serial", "parallel", "fused"):
        y, states = jax.jit(lambda *a: apply_model(*a, cfg, mode=mode))(p, jnp.asarray(y_past), jnp.asarray(u))
        np.testing.assert_allclose(np.asarray(y), y_ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(np.asarray(states), s_ref, rtol=1e-9, atol=1e-11)


def test_the_projected_start_reproduces_y0_through_C_to_float32_precision():
    from complexndm_core.model.network import readout

    rng = np.random.default_rng(12)
    cfg = Config(exact_start="project")                             # the paper's shape, float32
    p = init_params(jax.random.key(7), cfg)
    y_past = jnp.asarray(rng.uniform(0.2, 1.2, size=(64, 32)), jnp.float32)
    u = jnp.asarray(rng.normal(size=(64, 3, 10)), jnp.float32)
    _, states = jax.jit(lambda *a: apply_model(*a, cfg))(p, y_past, u)
    y_at_0 = np.asarray(readout(p, states[:, 0, :]))
    np.testing.assert_allclose(y_at_0, np.asarray(y_past[:, -4:]), rtol=0, atol=2e-6)   # |y_0| <= 1.2
    _, free = jax.jit(lambda *a: apply_model(*a, Config()))(p, y_past, u)
    assert float(jnp.max(jnp.abs(readout(p, free[:, 0, :]) - y_past[:, -4:]))) > 0.1   # eq. 11's is not


@pytest.mark.parametrize("start", ["project", "offset"])
def test_an_exact_start_with_no_input_and_real_lambda_decays_from_y0(x64, start):
    # fu = 0 and every lambda = r real (the phase exp(-60) rad is 0 to float64; r is the magnitude
    # guard's largest, just below 1): x_t = r^t x_0, so y_t = Re(C x_t) = r^t y_0 when the start is
    # projected, and y_t = y_0 + (r^t - 1) Re(C f0(y_past)) with the offset: an analytic answer.
    from complexndm_core.model.eigen import eigenvalues
    from complexndm_core.model.network import complex_mlp, readout

    cfg = TINY.replace(exact_start=start)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(9), cfg))
    p["fu"]["out"] = jax.tree_util.tree_map(jnp.zeros_like, p["fu"]["out"])
    p["v_log"], p["theta_log"] = jnp.full_like(p["v_log"], -60.0), jnp.full_like(p["theta_log"], -60.0)
    r = float(jnp.real(eigenvalues(p["v_log"], p["theta_log"])[0]))
    assert 0.999 < r < 1.0
    rng = np.random.default_rng(13)
    y_past, u = jnp.asarray(rng.normal(size=(3, 12))), jnp.asarray(rng.normal(size=(3, 11, 10)))
    y0, decay = np.asarray(y_past[:, None, -4:]), r ** np.arange(1, 12)[None, :, None]
    want = decay * y0 if start == "project" else \
        y0 + (decay - 1.0) * np.asarray(readout(p, complex_mlp(p["f0"], y_past)))[:, None, :]
    for mode in ("serial", "parallel", "fused"):
        y, _ = apply_model(p, y_past, u, cfg, mode=mode)
        np.testing.assert_allclose(np.asarray(y), want, rtol=1e-10, atol=1e-12)


def test_weighted_inference_loss_is_its_definition(x64):
    rng = np.random.default_rng(14)
    y_hat, y = rng.normal(size=(3, 5, 4)) * 2, rng.normal(size=(3, 5, 4))
    w = np.array([0.5, 2.0, 1.0, 0.5])
    e = y_hat - y
    huber = np.where(np.abs(e) < 1, 0.5 * e ** 2, np.abs(e) - 0.5)
    want = np.mean(np.sum(huber * w, axis=-1))
    assert float(inference_loss(jnp.asarray(y_hat), jnp.asarray(y), jnp.asarray(w))) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("start", ["off", "project", "offset"])
def test_fused_losses_with_a_start_and_weights_equal_the_unfused_path(x64, start):
    from complexndm_core.model.losses import smoothness_loss_pairs
    from complexndm_core.model.network import forward_pairs, fused_losses

    rng = np.random.default_rng(15)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(10), TINY))
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 12), (5, 12, 10), (5, 12, 4)])
    w = jnp.asarray([0.3, 1.7, 1.2, 0.8])

    def unfused(p):
        y_hat, x0, xs = forward_pairs(p, y_past, u, "parallel", start)
        return inference_loss(y_hat, y, w), smoothness_loss_pairs(x0, xs)

    fused = lambda p: fused_losses(p, y_past, u, y, start, w)
    np.testing.assert_allclose(np.asarray(jax.jit(unfused)(p)), np.asarray(jax.jit(fused)(p)), rtol=1e-12)
    ga = jax.jit(jax.grad(lambda p: total_loss(*unfused(p), 0.1)))(p)
    gb = jax.jit(jax.grad(lambda p: total_loss(*fused(p), 0.1)))(p)
    for x, z in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- f0's linear path (not in the paper)

def _with_linear_path(cfg, key):
    """float64 parameters of ``cfg`` (``f0_linear`` on) with a random, nonzero linear path."""
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(key), cfg))
    rng = np.random.default_rng(key)
    p["f0"]["lin"] = {k: jnp.asarray(rng.normal(0.0, 0.3, v.shape)) for k, v in p["f0"]["lin"].items()}
    return p


def test_the_linear_path_adds_its_parameters_and_starts_at_zero():
    cfg = Config(f0_linear=True, exact_start="offset")
    p = init_params(jax.random.key(0), cfg)
    assert count_params(p) == 8032 + 2 * 32 * 32 and set(p["f0"]["lin"]) == {"w_re", "w_im"}
    assert "lin" not in init_params(jax.random.key(0), Config())["f0"]
    rng = np.random.default_rng(1)
    y_past = jnp.asarray(rng.uniform(0.2, 1.2, (8, 32)), jnp.float32)
    u = jnp.asarray(rng.normal(size=(8, 16, 10)), jnp.float32)
    plain = {**p, "f0": {k: v for k, v in p["f0"].items() if k != "lin"}}
    np.testing.assert_array_equal(np.asarray(apply_model(p, y_past, u, cfg)[0]),
                                  np.asarray(apply_model(plain, y_past, u, cfg.replace(f0_linear=False))[0]))


@pytest.mark.parametrize("start", ["off", "offset", "project"])
def test_the_linear_path_matches_numpy_in_every_form_and_mode(x64, start):
    from complexndm_core.model.network import literal_forward

    cfg = TINY.replace(f0_linear=True, exact_start=start)
    p = _with_linear_path(cfg, 21)
    rng = np.random.default_rng(22)
    y_past, u = rng.normal(size=(4, 12)), rng.normal(size=(4, 11, 10))
    y_ref, s_ref = numpy_start_model(p, y_past, u, start)
    y_lit, s_lit = jax.jit(lambda *a: literal_forward(*a, start))(p, jnp.asarray(y_past), jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(y_lit), y_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(s_lit), s_ref, rtol=1e-9, atol=1e-11)
    for mode in ("serial", "parallel", "fused"):
        y, states = jax.jit(lambda *a: apply_model(*a, cfg, mode=mode))(p, jnp.asarray(y_past), jnp.asarray(u))
        np.testing.assert_allclose(np.asarray(y), y_ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(np.asarray(states), s_ref, rtol=1e-9, atol=1e-11)


def test_the_linear_path_learns_in_the_fused_step_as_in_the_unfused_one(x64):
    from complexndm_core.model.losses import smoothness_loss_pairs
    from complexndm_core.model.network import forward_pairs, fused_losses

    cfg = TINY.replace(f0_linear=True, exact_start="offset")
    p = _with_linear_path(cfg, 23)
    rng = np.random.default_rng(24)
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 12), (5, 12, 10), (5, 12, 4)])

    def unfused(p):
        y_hat, x0, xs = forward_pairs(p, y_past, u, "serial", "offset")
        return inference_loss(y_hat, y), smoothness_loss_pairs(x0, xs)

    fused = lambda p: fused_losses(p, y_past, u, y, "offset")
    ga = jax.jit(jax.grad(lambda p: total_loss(*unfused(p), 0.1)))(p)
    gb = jax.jit(jax.grad(lambda p: total_loss(*fused(p), 0.1)))(p)
    for x, z in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=1e-9, atol=1e-12)
    assert float(jnp.abs(ga["f0"]["lin"]["w_re"]).max()) > 0.0


# --------------------------------------------------------------------------- fu's steady-state form (not in the paper)

@pytest.mark.parametrize("start", ["off", "offset"])
def test_the_steady_form_matches_numpy_in_every_form_and_mode(x64, start):
    from complexndm_core.model.losses import smoothness_loss_pairs
    from complexndm_core.model.network import forward_pairs, fused_losses, literal_forward

    cfg = TINY.replace(steady_fu=True, f0_linear=True, exact_start=start)
    p = _with_linear_path(cfg, 31)
    assert count_params(p) == count_params(init_params(jax.random.key(0), cfg.replace(steady_fu=False)))
    rng = np.random.default_rng(32)
    y_past, u = rng.normal(size=(4, 12)), rng.normal(size=(4, 12, 10))
    y_ref, s_ref = numpy_start_model(p, y_past, u, start)
    y_lit, _ = jax.jit(lambda *a: literal_forward(*a, start))(p, jnp.asarray(y_past), jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(y_lit), y_ref, rtol=1e-9, atol=1e-11)
    for mode in ("serial", "parallel", "fused"):
        y, states = jax.jit(lambda *a: apply_model(*a, cfg, mode=mode))(p, jnp.asarray(y_past), jnp.asarray(u))
        np.testing.assert_allclose(np.asarray(y), y_ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(np.asarray(states), s_ref, rtol=1e-9, atol=1e-11)
    y = jnp.asarray(rng.normal(size=(4, 12, 4)))

    def unfused(p):
        y_hat, x0, xs = forward_pairs(p, jnp.asarray(y_past), jnp.asarray(u), "parallel", start)
        return inference_loss(y_hat, y), smoothness_loss_pairs(x0, xs)

    fused = lambda p: fused_losses(p, jnp.asarray(y_past), jnp.asarray(u), y, start)
    ga = jax.jit(jax.grad(lambda p: total_loss(*unfused(p), 0.1)))(p)
    gb = jax.jit(jax.grad(lambda p: total_loss(*fused(p), 0.1)))(p)
    for x, z in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=1e-9, atol=1e-12)


def test_in_the_steady_form_a_held_input_settles_at_fu_of_it(x64):
    """With the input held, x_t -> fu(u) whatever lambda (|lambda| < 1): fu is the steady state."""
    cfg = TINY.replace(steady_fu=True)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(33), cfg))
    p["v_log"] = jnp.full_like(p["v_log"], -1.0)          # |lambda| = exp(-e^-1) = 0.69: settled after 200 steps
    u = jnp.broadcast_to(jnp.asarray(np.random.default_rng(34).normal(size=(1, 1, 10))), (1, 200, 10))
    _, states = apply_model(p, jnp.zeros((1, 12)), u, cfg, mode="serial")
    from complexndm_core.model.network import complex_mlp

    np.testing.assert_allclose(np.asarray(states[0, -1]), np.asarray(complex_mlp(p["fu"], u[0, :1]))[0], rtol=1e-9)
