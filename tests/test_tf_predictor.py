"""The final-time predictors x0 -> t_f: a constant, a least-squares linear fit on altitude
features, and a normalised 3 x 64 MLP trained by Adam; saving and loading them (atomic writes,
clear errors on damaged files), and the shipped default with its linear fallback."""

import json
import os
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import landing_jax.tf_predictor
from landing_jax.models import STATE_NAMES, sample_initial_states
from landing_jax.tf_predictor import (
    DEFAULT_FEATURES,
    AbstractTfPredictor,
    ConstantTfPredictor,
    LinearTfPredictor,
    MLPTfPredictor,
    _io,
    default_predictor,
    fit_linear,
    load_predictor,
    reference_linear_predictor,
    save_predictor,
    tf_features,
    train_mlp,
)


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def _smooth_tf(x0):
    """A smooth, positive, nonlinear synthetic t_f of x0 that the linear basis cannot fit."""
    z, rho = x0[:, 2], jnp.hypot(x0[:, 0], x0[:, 1])
    return (
        1.4
        + 2.7 * jnp.sqrt(z)
        + 0.005 * rho**2
        + jnp.sin(2 * x0[:, 6]) * jnp.cos(x0[:, 8])
        + 3.2 * x0[:, 3] ** 2
    )


@pytest.fixture(scope="module")
def x0() -> jax.Array:
    return sample_initial_states(jax.random.key(0), 2000)


@pytest.fixture(scope="module")
def predictors(x0) -> dict[str, AbstractTfPredictor]:
    """One predictor of each class, with nontrivial parameters."""
    tf = _smooth_tf(x0)
    return {
        "constant": ConstantTfPredictor(17.5),
        "linear": fit_linear(x0, tf),
        "linear_raw": fit_linear(x0, tf, ("sqrt_z", "vx", "phi", "psi")),
        "mlp": MLPTfPredictor.from_data(x0, tf, key=jax.random.key(3)),
        "mlp_softplus": MLPTfPredictor.from_data(
            x0, tf, width_size=8, depth=2, activation="softplus", key=jax.random.key(4)
        ),
    }


# ---------------------------------------------------------------------------------------------
# Predictors


def test_constant_predictor_shapes_and_values(x0):
    assert float(ConstantTfPredictor()(x0[0])) == 24.0
    tf = ConstantTfPredictor(12.5)(x0[:7])
    assert tf.shape == (7,) and tf.dtype == jnp.float64
    np.testing.assert_array_equal(tf, 12.5)
    assert ConstantTfPredictor(3.0)(x0[0]).shape == ()


def test_features_by_name():
    x = jnp.array([3.0, -4.0, 9.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
    np.testing.assert_allclose(tf_features(x), [3.0, 5.0, 9.0])  # sqrt(z), |p_xy|, z
    assert DEFAULT_FEATURES == ("sqrt_z", "rho_xy", "z")
    np.testing.assert_array_equal(tf_features(x, STATE_NAMES), x)  # raw components
    below_ground = x.at[2].set(-1.0)
    assert float(tf_features(below_ground, ("sqrt_z",))[0]) == 0.0  # sqrt(max(z, 0))
    assert tf_features(jnp.stack([x, x]), ("z", "psi")).shape == (2, 2)
    with pytest.raises(ValueError, match="unknown"):
        tf_features(x, ("altitude",))


def test_linear_fit_recovers_known_coefficients(x0):
    names = ("sqrt_z", "rho_xy", "z", "vx", "theta")
    weights, bias = jnp.array([2.697, -0.0252, 0.013, -0.7, 1.9]), 1.395
    tf = bias + tf_features(x0, names) @ weights
    fit = fit_linear(x0, tf, names)
    assert isinstance(fit, LinearTfPredictor) and fit.feature_names == names
    np.testing.assert_allclose(fit.weights, weights, rtol=0, atol=1e-8)
    np.testing.assert_allclose(fit.bias, bias, rtol=0, atol=1e-8)
    np.testing.assert_allclose(fit(x0), tf, rtol=0, atol=1e-8)
    assert LinearTfPredictor.fit(x0, tf, names).feature_names == names


def test_linear_fit_ignores_constant_features(x0):
    """The angular rates are zero on the initial set: their columns are collinear with the
    bias, and the minimum-norm solution gives them zero weight."""
    names = ("sqrt_z", "rho_xy", "p", "q", "r")
    tf = 1.395 + 2.697 * tf_features(x0, ("sqrt_z",))[:, 0]
    fit = fit_linear(x0, tf, names)
    np.testing.assert_allclose(fit.weights, [2.697, 0, 0, 0, 0], atol=1e-8)
    np.testing.assert_allclose(fit.bias, 1.395, atol=1e-8)


def test_reference_linear_predictor():
    x = jnp.zeros(12).at[:3].set([3.0, 4.0, 25.0])
    ref = reference_linear_predictor()
    np.testing.assert_allclose(ref(x), 1.395 + 2.697 * 5.0 - 0.0252 * 5.0, rtol=1e-14)


def test_linear_predictor_validates_shapes():
    with pytest.raises(ValueError, match="weights"):
        LinearTfPredictor(jnp.ones(2), 0.0, DEFAULT_FEATURES)
    with pytest.raises(ValueError, match="unknown"):
        LinearTfPredictor(jnp.ones(1), 0.0, ("height",))
    with pytest.raises(ValueError, match="shape"):
        ConstantTfPredictor()(jnp.zeros((3, 11)))


def test_mlp_architecture_and_normalisation(x0):
    tf = _smooth_tf(x0)
    mlp = MLPTfPredictor.from_data(x0, tf, key=jax.random.key(0))
    assert (mlp.width_size, mlp.depth, mlp.activation) == (64, 3, "tanh")  # the paper's 3 x 64
    assert len(mlp.mlp.layers) == 4 and mlp.mlp.layers[0].weight.shape == (64, 12)
    np.testing.assert_allclose(mlp.x0_mean, jnp.mean(x0, axis=0))
    # The angular rates have zero spread on the initial set: scale 1, not 0.
    np.testing.assert_array_equal(mlp.x0_scale[9:], 1.0)
    np.testing.assert_allclose(mlp.x0_scale[:9], jnp.std(x0[:, :9], axis=0))
    np.testing.assert_allclose(mlp.log_tf_mean, jnp.mean(jnp.log(tf)))
    # Untrained, the output sits near the geometric mean of the training t_f.
    assert abs(float(jnp.mean(jnp.log(mlp(x0)))) - float(mlp.log_tf_mean)) < 0.5


def test_mlp_output_is_positive_everywhere(predictors):
    far = 1e3 * jax.random.normal(jax.random.key(1), (500, 12))
    for name in ("mlp", "mlp_softplus"):
        tf = predictors[name](far)
        assert bool(jnp.all(tf > 0)) and bool(jnp.all(jnp.isfinite(tf)))


@pytest.mark.parametrize("name", ["constant", "linear", "linear_raw", "mlp"])
def test_batched_and_single_inputs_agree(predictors, x0, name):
    predictor = predictors[name]
    batch = predictor(x0[:6])
    assert batch.shape == (6,)
    single = jnp.stack([predictor(x) for x in x0[:6]])
    np.testing.assert_allclose(single, batch, rtol=1e-13, atol=0)
    np.testing.assert_allclose(predictor(x0[:6].reshape(2, 3, 12)), batch.reshape(2, 3))
    np.testing.assert_allclose(jax.vmap(predictor)(x0[:6]), batch, rtol=1e-13)


@pytest.mark.parametrize("name", ["linear", "mlp"])
def test_jit_and_finite_gradients(predictors, name):
    predictor = predictors[name]
    x = jnp.zeros(12).at[2].set(10.0)  # p_xy = 0: the safe norm keeps the gradient finite
    grad = eqx.filter_jit(jax.grad(lambda x, p: p(x)))(x, predictor)
    assert grad.shape == (12,) and bool(jnp.all(jnp.isfinite(grad)))
    assert float(grad[2]) > 0  # higher start, longer landing
    np.testing.assert_allclose(eqx.filter_jit(lambda p, x: p(x))(predictor, x), predictor(x))


# ---------------------------------------------------------------------------------------------
# Training


def test_mlp_training_beats_linear_fit(x0):
    tf = _smooth_tf(x0)
    mlp, history = train_mlp(x0, tf, key=jax.random.key(1), epochs=100)
    assert isinstance(mlp, MLPTfPredictor)
    assert history["train_rmse"].shape == history["val_rmse"].shape == (100,)
    assert isinstance(history["val_rmse"], np.ndarray)
    val, train = history["val_index"], history["train_index"]
    assert len(val) == 200 and len(train) == 1800
    assert len(np.intersect1d(val, train)) == 0
    linear = fit_linear(x0[train], tf[train])
    linear_rmse = _rmse(linear(x0[val]), tf[val])
    mlp_rmse = _rmse(mlp(x0[val]), tf[val])
    np.testing.assert_allclose(history["val_rmse"][-1], mlp_rmse, rtol=1e-10)
    assert linear_rmse > 0.45  # the synthetic t_f is far from linear in the features
    assert mlp_rmse < 0.3 and mlp_rmse < 0.5 * linear_rmse
    assert history["val_rmse"][-1] < 0.2 * history["val_rmse"][0]
    # The normalisation statistics are those of the training split, and are not trained.
    np.testing.assert_allclose(mlp.x0_mean, jnp.mean(x0[train], axis=0))
    np.testing.assert_allclose(mlp.log_tf_mean, jnp.mean(jnp.log(tf[train])))


def test_mlp_training_on_fewer_samples_than_a_batch(x0):
    x, tf = x0[:87], _smooth_tf(x0[:87])
    mlp, history = train_mlp(x, tf, key=jax.random.key(2), epochs=30, batch_size=128)
    assert history["train_rmse"].shape == (30,) and len(history["val_index"]) == 9
    assert np.all(np.isfinite(history["train_rmse"])) and np.all(np.isfinite(history["val_rmse"]))
    assert history["train_rmse"][-1] < history["train_rmse"][0]
    assert mlp(x).shape == (87,)
    _, no_val = train_mlp(x, tf, key=jax.random.key(2), epochs=2, validation_fraction=0.0)
    assert len(no_val["val_index"]) == 0 and np.all(np.isnan(no_val["val_rmse"]))


# ---------------------------------------------------------------------------------------------
# Saving and loading


@pytest.mark.parametrize("name", ["constant", "linear", "linear_raw", "mlp", "mlp_softplus"])
def test_save_load_round_trip(predictors, x0, tmp_path, name):
    predictor = predictors[name]
    path = tmp_path / f"{name}.eqx"
    save_predictor(path, predictor)
    loaded = load_predictor(path)
    assert type(loaded) is type(predictor)
    np.testing.assert_array_equal(loaded(x0[:50]), predictor(x0[:50]))
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(predictor)
    header = json.loads(path.read_bytes().split(b"\n", 1)[0])
    assert header["class"] == type(predictor).__name__
    assert os.listdir(tmp_path) == [path.name]  # no temporary file left behind


def test_a_saved_network_loads_without_running_its_constructor(predictors, tmp_path, monkeypatch):
    # Its skeleton is only traced and its leaves read as NumPy: building it (initialising the
    # weights the file replaces) and reading leaf by leaf ran 18 eager JAX operations, each
    # compiled on its first use in a process, 2-6 s of a fresh process's first landing.
    from jax._src import dispatch

    path = tmp_path / "mlp.eqx"
    save_predictor(path, predictors["mlp"])
    calls, apply = [], dispatch.apply_primitive
    monkeypatch.setattr(dispatch, "apply_primitive", lambda prim, *a, **k: calls.append(prim) or apply(prim, *a, **k))
    loaded = load_predictor(path)
    assert len(calls) <= 1, calls  # equinox's own type probe, jnp.array(0)
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(eqx.filter(loaded, eqx.is_array)))


def test_save_overwrites_atomically(predictors, tmp_path):
    path = tmp_path / "tf.eqx"
    save_predictor(path, predictors["linear"])
    before = path.read_bytes()
    with pytest.raises(TypeError):
        save_predictor(path, object())  # fails before anything is written
    assert path.read_bytes() == before and os.listdir(tmp_path) == [path.name]
    save_predictor(path, predictors["constant"])
    assert isinstance(load_predictor(path), ConstantTfPredictor)
    assert os.listdir(tmp_path) == [path.name]


@pytest.mark.parametrize("keep", [0, 10, "header", "half", -1])
def test_truncated_file_raises_value_error(predictors, tmp_path, keep):
    path = tmp_path / "mlp.eqx"
    save_predictor(path, predictors["mlp"])
    data = path.read_bytes()
    header_end = data.index(b"\n") + 1
    size = {"header": header_end, "half": (header_end + len(data)) // 2}.get(keep, keep)
    path.write_bytes(data[:size])
    with pytest.raises(ValueError, match="corrupt or truncated") as info:
        load_predictor(path)
    assert str(path) in str(info.value)


def test_random_and_damaged_files_raise_value_error(predictors, tmp_path):
    rng = np.random.default_rng(0)
    random_file = tmp_path / "random.eqx"
    random_file.write_bytes(rng.bytes(5000))
    with pytest.raises(ValueError, match="random.eqx"):
        load_predictor(random_file)

    path = tmp_path / "linear.eqx"
    save_predictor(path, predictors["linear"])
    header, leaves = path.read_bytes().split(b"\n", 1)
    damaged = {
        "trailing": path.read_bytes() + b"\0",
        "unknown_class": header.replace(b"LinearTfPredictor", b"SplineTf") + b"\n" + leaves,
        "wrong_shape": header.replace(b'"z"]', b'"z", "vx"]') + b"\n" + leaves,
        "not_json": b"{not json\n" + leaves,
    }
    for name, data in damaged.items():
        bad = tmp_path / f"{name}.eqx"
        bad.write_bytes(data)
        with pytest.raises(ValueError, match=f"{name}.eqx"):
            load_predictor(bad)
    with pytest.raises(FileNotFoundError):
        load_predictor(tmp_path / "missing.eqx")


def test_default_predictor_falls_back_to_linear_fit(monkeypatch, tmp_path):
    monkeypatch.setattr(_io, "DEFAULT_PREDICTOR_PATH", tmp_path / "absent.eqx")
    with pytest.warns(UserWarning, match="linear fit"):
        predictor = default_predictor()
    x = jnp.zeros(12).at[2].set(49.0)
    np.testing.assert_allclose(predictor(x), reference_linear_predictor()(x))
    np.testing.assert_allclose(predictor(x), 1.395 + 2.697 * 7.0)


def test_default_predictor_loads_shipped_file(monkeypatch, tmp_path, predictors, x0):
    path = tmp_path / "default_tf_mlp.eqx"
    save_predictor(path, predictors["mlp"])
    monkeypatch.setattr(_io, "DEFAULT_PREDICTOR_PATH", path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        predictor = default_predictor()
    assert isinstance(predictor, MLPTfPredictor)
    np.testing.assert_array_equal(predictor(x0[:5]), predictors["mlp"](x0[:5]))


def test_default_predictor_path_is_in_the_package():
    package = Path(landing_jax.tf_predictor.__file__).resolve().parent
    assert _io.DEFAULT_PREDICTOR_PATH == package / "default_tf_mlp.eqx"
