"""The PINN engine on problems with known solutions (no granular physics here).

Problem: k u'' = -pi^2 sin(pi x) on [0, 1], u(0) = u(1) = 0, whose solution is
u = sin(pi x) / k. Forward: k known. Inverse: k = 2 unknown, learned from data of u.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pinn


class Model(eqx.Module):
    field: pinn.Field
    scalars: dict


def _hard(x, raw):
    # u(0) = u(1) = 0 for any raw output: a hard constraint through the output transform.
    return x * (1 - x) * raw


def make_model(key, k=None, hard=True, **kwargs):
    net = pinn.MLP(1, 1, width=16, depth=2, key=key, **kwargs)
    field = pinn.Field(net, pinn.Affine.from_bounds(0.0, 1.0), _hard if hard else
                       (lambda x, raw: raw))
    return Model(field, {} if k is None else {"k": pinn.Positive(k)})


@functools.cache  # one loss object per setting, so its compiled steps are reused
def poisson_loss(k_true=2.0, data=False, hard=True, n=64):
    def coefficient(model):
        return model.scalars["k"]() if "k" in model.scalars else k_true

    def residual(model, x):
        def point(xi):
            u = lambda z: model.field(z)[0]  # noqa: E731
            _, _, uxx = pinn.value_and_derivatives(u, xi, 0)
            return coefficient(model) * uxx + jnp.pi**2 * jnp.sin(jnp.pi * xi[0])
        return jax.vmap(point)(x)

    terms = {"pde": pinn.Term(residual)}
    if not hard:
        terms["bc"] = pinn.Term(lambda m, x: jax.vmap(m.field)(x)[:, 0], weight=20.0,
                                kind="bc")
    if data:
        terms["data"] = pinn.Term(lambda m, d: jax.vmap(m.field)(d[0])[:, 0] - d[1],
                                  weight=10.0, kind="data")
    xd = jnp.linspace(0.05, 0.95, 10)[:, None]
    ud = jnp.sin(jnp.pi * xd[:, 0]) / k_true

    def sample(key):
        batch = {"pde": pinn.stratified(key, 0.0, 1.0, n)}
        if not hard:
            batch["bc"] = jnp.array([[0.0], [1.0]])
        if data:
            batch["data"] = (xd, ud)
        return batch

    return pinn.Loss(terms), sample


def error(model, k_true=2.0):
    x = jnp.linspace(0, 1, 101)[:, None]
    u = jax.vmap(model.field)(x)[:, 0]
    return float(jnp.max(jnp.abs(u - jnp.sin(jnp.pi * x[:, 0]) / k_true)))


def test_forward_poisson_reaches_known_solution():
    loss, sample = poisson_loss()
    model, info = pinn.train(make_model(jax.random.key(0)), loss, sample,
                             key=jax.random.key(1), adam_steps=500, lbfgs_steps=500,
                             learning_rate=1e-2)
    assert error(model) < 1e-4  # max |u| is 0.5
    assert info.history.size == info.iterations
    assert info.history[-1] < 1e-3 * info.history[0]
    assert info.steps_per_second["adam"] > 0 and info.steps_per_second["lbfgs"] > 0


def test_unseen_points_tell_a_network_fitted_to_its_batch():
    """L-BFGS alone on 3 residual points fits them and not the equation between them:
    the term on points it never saw is orders above the batch's. On 64 points, trained
    as above, the two agree."""
    loss, sample = poisson_loss(n=3)
    _, info = pinn.train(make_model(jax.random.key(0)), loss, sample, key=jax.random.key(1),
                         adam_steps=0, lbfgs_steps=500)
    assert set(info.parts_unseen) == {"pde"}
    assert info.parts_unseen["pde"] > 100 * info.parts["pde"]
    loss, sample = poisson_loss()
    _, info = pinn.train(make_model(jax.random.key(0)), loss, sample, key=jax.random.key(1),
                         adam_steps=500, lbfgs_steps=500, learning_rate=1e-2)
    assert info.parts_unseen["pde"] < 10 * info.parts["pde"]


def test_soft_boundary_terms_and_fourier_features():
    loss, sample = poisson_loss(hard=False)
    model, info = pinn.train(make_model(jax.random.key(0), hard=False, fourier=8), loss,
                             sample, key=jax.random.key(1), adam_steps=500,
                             lbfgs_steps=1000, learning_rate=1e-2)
    assert set(info.parts) == {"pde", "bc"}
    assert info.parts["bc"] < 1e-5
    assert error(model) < 5e-3  # 1 % of max |u| = 0.5 (soft walls converge slower)


def test_inverse_recovers_unknown_coefficient():
    loss, sample = poisson_loss(data=True)
    model0 = make_model(jax.random.key(0), k=1.0)
    assert pinn.gradient_ratios(model0, loss, sample(jax.random.key(2)))["k"] > 1e-3
    model, info = pinn.train(model0, loss, sample, key=jax.random.key(1), adam_steps=500,
                             lbfgs_steps=500, learning_rate=1e-2,
                             report=lambda m: pinn.values(m.scalars))
    assert abs(float(model.scalars["k"]()) - 2.0) < 1e-3
    assert abs(info.scalars["k"] - 2.0) < 1e-3


def test_positive_parameterisation():
    p = pinn.Positive(0.83)
    assert float(p()) == pytest.approx(0.83, rel=1e-15)
    assert float(p.log_value) == pytest.approx(np.log(0.83))
    # Any raw value maps to a positive one.
    assert float(eqx.tree_at(lambda q: q.log_value, p, jnp.asarray(-50.0))()) > 0
    with pytest.raises(ValueError, match="positive"):
        pinn.Positive(-1.0)
    with pytest.raises(ValueError, match="scalar"):
        pinn.Positive(jnp.ones(2))
    r = pinn.Real(300.0, scale=100.0)
    assert float(r.raw) == 3.0 and float(r()) == 300.0


def test_early_stopping_on_tolerance():
    loss, sample = poisson_loss()
    _, info = pinn.train(make_model(jax.random.key(0)), loss, sample, key=jax.random.key(1),
                         adam_steps=2000, lbfgs_steps=2000, learning_rate=1e-2, tol=1e-2)
    assert "tol" in info.stopped
    assert info.iterations < 4000
    assert info.history[-1] <= 1e-2


def test_same_seed_same_run_and_different_seed_differs():
    loss, sample = poisson_loss()

    def run(seed):
        return pinn.train(make_model(jax.random.key(seed)), loss, sample,
                          key=jax.random.key(seed), adam_steps=250, lbfgs_steps=250,
                          learning_rate=1e-2)[1]

    a, b, c = run(0), run(0), run(1)
    np.testing.assert_array_equal(a.history, b.history)
    assert not np.array_equal(a.history, c.history)


def test_negligible_gradient_is_reported():
    # The coefficient appears only in a term weighted 1e-12: it is not identifiable.
    loss, sample = poisson_loss(data=True)
    weak = pinn.Loss({**loss.terms, "pde": pinn.Term(loss.terms["pde"].residual,
                                                     weight=1e-12)})
    model = make_model(jax.random.key(0), k=1.0)
    with pytest.warns(pinn.NegligibleGradientWarning, match="k"):
        ratios = pinn.check_gradients(model, weak, sample(jax.random.key(0)))
    assert ratios["k"] < 1e-5


def test_progress_lines(capsys):
    loss, sample = poisson_loss(data=True)
    pinn.train(make_model(jax.random.key(0), k=1.0), loss, sample, key=jax.random.key(1),
               adam_steps=500, lbfgs_steps=250, learning_rate=1e-2, progress=True,
               report=lambda m: pinn.values(m.scalars))
    out = capsys.readouterr().out
    assert "adam" in out and "lbfgs" in out and "k=" in out and "it/s" in out


def test_monitor_records_every_chunk():
    """`monitor(model)` runs after every chunk of both stages; `TrainInfo.monitored` holds
    (iteration, training seconds, values), the values those of the model at that point
    (here the learned coefficient, which the report shows at the end)."""
    loss, sample = poisson_loss(data=True)
    seen = []

    def monitor(model):
        seen.append(float(pinn.values(model.scalars)["k"]))
        return {"k": seen[-1]}

    _, info = pinn.train(make_model(jax.random.key(0), k=1.0), loss, sample,
                         key=jax.random.key(1), adam_steps=300, lbfgs_steps=100, chunk=100,
                         learning_rate=1e-2, report=lambda m: pinn.values(m.scalars),
                         monitor=monitor)
    assert [m[0] for m in info.monitored] == [100, 200, 300, 400]
    seconds = [m[1] for m in info.monitored]
    assert all(b >= a for a, b in zip(seconds, seconds[1:])) and seconds[-1] <= info.wall_time
    assert [m[2]["k"] for m in info.monitored] == seen
    assert info.monitored[-1][2]["k"] == info.scalars["k"]
    assert info.monitored[0][2]["k"] != info.monitored[-1][2]["k"]


def test_bad_arguments():
    loss, sample = poisson_loss()
    with pytest.raises(ValueError, match="adam_steps"):
        pinn.train(make_model(jax.random.key(0)), loss, sample, key=jax.random.key(0),
                   adam_steps=-1)
    with pytest.raises(ValueError, match="width"):
        pinn.MLP(1, 1, width=0, key=jax.random.key(0))
    with pytest.raises(ValueError, match="kind"):
        pinn.Term(lambda m, x: x, kind="nonsense")


def test_residual_adaptive_follows_the_residual():
    """RAD draws candidates with p ~ r^k / mean(r^k) + c. A residual of 1 on 10 % of the
    candidates and 0 elsewhere (mean 0.1) gives them the density 10 + 1 against 1, so
    (k = 1, c = 1) they take 0.1 x 11 / (0.1 x 11 + 0.9) = 0.55 of the picks; a large c
    is uniform (0.1). No candidate twice; bad arguments are refused by name."""
    m = 10000
    points = jnp.stack([jnp.arange(m, dtype=float), jnp.zeros(m)], 1)
    hot = jnp.arange(m) < m // 10
    residual = jnp.where(hot, 1.0, 0.0)
    share = {}
    for c in (1.0, 1e6):
        # 2 % of the pool: drawing without replacement barely depletes the hot ones.
        picked = pinn.residual_adaptive(jax.random.key(0), points, residual, 200, c=c)
        index = np.asarray(picked[:, 0]).astype(int)
        assert len(np.unique(index)) == 200
        share[c] = float(np.mean(index < m // 10))
    assert abs(share[1.0] - 0.55) < 0.1 and abs(share[1e6] - 0.1) < 0.06
    # c = 0 follows the residual alone: only hot points; with no residual anywhere, uniform.
    picked = pinn.residual_adaptive(jax.random.key(1), points, residual, 200, c=0.0)
    assert np.all(np.asarray(picked[:, 0]) < m // 10)
    flat = pinn.residual_adaptive(jax.random.key(1), points, 0 * residual, 200, c=0.0)
    flat = np.asarray(flat[:, 0]).astype(int)
    # (Without the fall-back JAX takes the first 200 candidates for NaN probabilities.)
    assert len(np.unique(flat)) == 200 and abs(np.mean(flat < m // 10) - 0.1) < 0.06
    with pytest.raises(ValueError, match="`n`"):
        pinn.residual_adaptive(jax.random.key(0), points, residual, m + 1)
    with pytest.raises(ValueError, match="shapes"):
        pinn.residual_adaptive(jax.random.key(0), points, residual[:10], 5)
    with pytest.raises(ValueError, match="`k` and `c`"):
        pinn.residual_adaptive(jax.random.key(0), points, residual, 5, c=-1.0)
