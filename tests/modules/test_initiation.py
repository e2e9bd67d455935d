"""InitiationClassifier against scikit-learn (paper section 3.3, appendix A.7).

The classifier fits scikit-learn SVMs and evaluates them in torch; every number here is compared with a
scikit-learn SVM refitted in the test on the same float64 data with the same settings.
"""

from __future__ import annotations

import io
import logging

import numpy as np
import pytest
import torch
from sklearn.svm import SVC, OneClassSVM

from torchrl_dsc.modules import InitiationClassifier, NotFittedError

OBS_DIM = 7
FEATURE_SETS = [(0, 1), (0, 3, 5), (6, 2)]  # subsets of a wider observation, including a non-sorted one
SEEDS = [0, 1, 2]
TOL = 1e-5


def _data(seed: int, n_pos: int = 60, n_neg: int = 45, n_query: int = 300):
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.5, 2.0, size=OBS_DIM)
    pos = (rng.normal(size=(n_pos, OBS_DIM)) * scale).astype(np.float32)
    neg = (rng.normal(size=(n_neg, OBS_DIM)) * scale + 1.5).astype(np.float32)
    query = (rng.normal(size=(n_query, OBS_DIM)) * scale * 1.5 + 0.5).astype(np.float32)
    return pos, neg, query


def _features(x: np.ndarray, idx) -> np.ndarray:
    # Exactly the float64 values the classifier hands to scikit-learn.
    return x[:, list(idx)].astype(np.float64)


def _roundtrip(clf: InitiationClassifier, idx, nu: float) -> InitiationClassifier:
    buf = io.BytesIO()
    torch.save(clf.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    fresh = InitiationClassifier(idx, nu=nu, separate_indicators=clf.separate_indicators)
    assert not fresh.is_fitted
    fresh.load_state_dict(state)
    return fresh


def _check_against(clf: InitiationClassifier, sk, query: np.ndarray, idx, positive_label) -> None:
    q = _features(query, idx)
    expected = sk.decision_function(q)
    got = clf.decision_function(torch.from_numpy(query)).double().numpy()
    assert got.shape == (len(query),)
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL)
    # Membership equals predict wherever the decision is farther from the boundary than the float32 tolerance
    # (a query closer than TOL could legitimately flip); such queries are rare.
    member = clf(torch.from_numpy(query)).numpy()
    assert member.dtype == np.bool_
    clear = np.abs(expected) > TOL
    assert clear.sum() >= len(query) - 2
    np.testing.assert_array_equal(member[clear], (sk.predict(q) == positive_label)[clear])
    # Both sides of the boundary are exercised.
    assert 0 < member.sum() < len(member)


@pytest.mark.parametrize("idx", FEATURE_SETS)
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("nu", [0.1, 0.3])
def test_one_class_matches_sklearn_before_and_after_roundtrip(seed, idx, nu):
    pos, _, query = _data(seed)
    clf = InitiationClassifier(idx, nu=nu, separate_indicators=False).fit_one_class(torch.from_numpy(pos))
    assert clf.kind_name == "one-class"
    sk = OneClassSVM(kernel="rbf", nu=nu, gamma="scale").fit(_features(pos, idx))
    np.testing.assert_allclose(float(clf.resolved_gamma), sk._gamma, rtol=1e-6)
    _check_against(clf, sk, query, idx, positive_label=1)
    fresh = _roundtrip(clf, idx, nu)
    assert fresh.kind_name == "one-class"
    assert fresh.support_vectors.shape == clf.support_vectors.shape
    _check_against(fresh, sk, query, idx, positive_label=1)
    q = torch.from_numpy(query)
    assert torch.equal(fresh.decision_function(q), clf.decision_function(q))


@pytest.mark.parametrize("idx", FEATURE_SETS)
@pytest.mark.parametrize("seed", SEEDS)
def test_two_class_matches_sklearn_before_and_after_roundtrip(seed, idx):
    pos, neg, query = _data(seed)
    clf = InitiationClassifier(idx, separate_indicators=False)
    clf.fit_two_class(torch.from_numpy(pos), torch.from_numpy(neg))
    assert clf.kind_name == "two-class"
    x = np.concatenate([_features(pos, idx), _features(neg, idx)])
    y = np.r_[np.ones(len(pos), dtype=int), np.zeros(len(neg), dtype=int)]
    sk = SVC(kernel="rbf", gamma="scale", class_weight="balanced").fit(x, y)
    _check_against(clf, sk, query, idx, positive_label=1)
    fresh = _roundtrip(clf, idx, nu=0.1)
    assert fresh.kind_name == "two-class"
    _check_against(fresh, sk, query, idx, positive_label=1)


def test_fit_on_features_equals_fit_on_full_observations():
    pos, neg, query = _data(5)
    idx = (0, 3, 5)
    full = InitiationClassifier(idx).fit_two_class(torch.from_numpy(pos), torch.from_numpy(neg))
    feat = InitiationClassifier(idx).fit_two_class(torch.from_numpy(pos[:, idx]),
                                                   torch.from_numpy(neg[:, idx]))
    q = torch.from_numpy(query)
    torch.testing.assert_close(full.decision_function(q), feat.decision_function(q), rtol=0, atol=1e-6)


def test_batched_leading_dims():
    pos, _, query = _data(3)
    clf = InitiationClassifier((0, 1)).fit_one_class(torch.from_numpy(pos))
    q = torch.from_numpy(query[:240]).reshape(4, 60, OBS_DIM)
    flat = clf.decision_function(q.reshape(-1, OBS_DIM))
    assert clf.decision_function(q).shape == (4, 60)
    torch.testing.assert_close(clf.decision_function(q).reshape(-1), flat, rtol=0, atol=1e-6)
    assert clf(q).shape == (4, 60)


def test_unfitted_raises_not_fitted_error():
    clf = InitiationClassifier((0, 1))
    assert not clf.is_fitted and clf.kind_name == "unfitted"
    obs = torch.zeros(3, OBS_DIM)
    with pytest.raises(NotFittedError):
        clf.decision_function(obs)
    with pytest.raises(NotFittedError):
        clf(obs)
    # A fresh, unfitted classifier loaded from an unfitted one stays unfitted.
    fresh = _roundtrip(clf, (0, 1), 0.1)
    with pytest.raises(NotFittedError):
        fresh(obs)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_points_raise_value_error(bad):
    pos, neg, _ = _data(0)
    clf = InitiationClassifier((0, 3))
    p = pos.copy()
    p[4, 3] = bad  # a feature the classifier uses
    with pytest.raises(ValueError, match="NaN or inf"):
        clf.fit_one_class(torch.from_numpy(p))
    with pytest.raises(ValueError, match="NaN or inf"):
        clf.fit_two_class(torch.from_numpy(p), torch.from_numpy(neg))
    n = neg.copy()
    n[0, 0] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        clf.fit_two_class(torch.from_numpy(pos), torch.from_numpy(n))
    assert not clf.is_fitted


def test_empty_raises_value_error():
    clf = InitiationClassifier((0, 1))
    with pytest.raises(ValueError):
        clf.fit_one_class(torch.zeros(0, OBS_DIM))
    with pytest.raises(ValueError):
        clf.fit_two_class(torch.zeros(0, OBS_DIM), torch.randn(5, OBS_DIM))
    with pytest.raises(ValueError):
        clf.fit_one_class(torch.zeros(0))
    assert not clf.is_fitted


@pytest.mark.parametrize("negatives", [None, "empty"])
def test_two_class_without_negatives_falls_back_to_one_class(negatives, caplog):
    pos, _, query = _data(1)
    idx = (0, 3, 5)
    nu = 0.2
    neg = None if negatives is None else torch.zeros(0, OBS_DIM)
    clf = InitiationClassifier(idx, nu=nu, separate_indicators=False)
    with caplog.at_level(logging.INFO, logger="torchrl_dsc.modules.initiation"):
        clf.fit_two_class(torch.from_numpy(pos), neg)
    assert clf.kind_name == "one-class"
    assert any("one-class" in r.getMessage() for r in caplog.records)
    sk = OneClassSVM(kernel="rbf", nu=nu, gamma="scale").fit(_features(pos, idx))
    _check_against(clf, sk, query, idx, positive_label=1)


def test_invalid_settings_raise():
    with pytest.raises(ValueError):
        InitiationClassifier(())
    with pytest.raises(ValueError):
        InitiationClassifier((0,), nu=0.0)
    with pytest.raises(ValueError):
        InitiationClassifier((0,), gamma=-1.0)


def test_two_class_refit_keeps_the_set_bounded():
    """An RBF SVC with a positive intercept calls states far from all data "inside"; the original code's one-class
    refit on the positives the SVC accepts (``refit_one_class=True``, what the chainer uses) does not."""
    import math

    angles = torch.linspace(0, 2 * math.pi, 40)
    positives = torch.stack([3 * angles.cos(), 3 * angles.sin()], -1)
    negatives = torch.randn(20, 2, generator=torch.Generator().manual_seed(0)) * 0.3
    far, on_ring = torch.tensor([[30.0, -30.0]]), torch.tensor([[3.0, 0.0]])
    svc = InitiationClassifier((0, 1)).fit_two_class(positives, negatives)
    refit = InitiationClassifier((0, 1)).fit_two_class(positives, negatives, refit_one_class=True)
    assert float(svc.intercept) > 0 and bool(svc(far))
    assert refit.kind_name == "one-class"
    assert not bool(refit(far)) and bool(refit(on_ring))


@pytest.mark.parametrize("idx", [(0, 3), (6, 2, 4)])
def test_bank_equals_each_classifier_and_sklearn(idx):
    """ClassifierBank (classifiers of different kinds, support-vector counts and scalings in one batched float64
    evaluation) gives each classifier's own decision values to float64 rounding and its memberships, which agree
    with scikit-learn's own SVMs refitted on the same points; a refit makes it stale."""
    from torchrl_dsc.modules.initiation import ClassifierBank

    classifiers, svms = [], []
    for seed, n_pos in zip(range(4), (60, 13, 90, 30)):
        pos, neg, _ = _data(seed, n_pos=n_pos)
        clf = InitiationClassifier(idx, nu=0.1, separate_indicators=False)
        if seed == 1:  # a two-class classifier among one-class ones
            clf.fit_two_class(torch.from_numpy(pos), torch.from_numpy(neg))
            svm = SVC(kernel="rbf", gamma="scale", class_weight="balanced")
            svm.fit(np.concatenate([_features(pos, idx), _features(neg, idx)]),
                    np.r_[np.ones(len(pos)), np.zeros(len(neg))])
        else:
            clf.fit_one_class(torch.from_numpy(pos))
            svm = OneClassSVM(kernel="rbf", nu=0.1, gamma="scale").fit(_features(pos, idx))
        classifiers.append(clf)
        svms.append(svm)
    assert len({c.support_vectors.shape[0] for c in classifiers}) > 1
    bank = ClassifierBank(classifiers)
    states = torch.from_numpy(_data(7, n_query=400)[2])
    decisions = bank.decision_function(states)
    inside = bank(states)
    assert inside.shape == (400, 4) and inside.any(0).all() and (~inside).any(0).all()
    for k, (clf, svm) in enumerate(zip(classifiers, svms)):
        own = clf.decision_function(states.double())
        torch.testing.assert_close(decisions[:, k], own, rtol=0, atol=1e-12)
        clear = decisions[:, k].abs() > 1e-9
        assert torch.equal(inside[clear, k], clf(states)[clear])
        sk = svm.decision_function(_features(states.numpy(), idx))
        expected = (sk > 0) if k == 1 else (sk >= 0)
        far = np.abs(sk) > 1e-4
        assert np.array_equal(inside.numpy()[far, k], expected[far])
    assert bank.is_current()
    classifiers[2].fit_one_class(torch.from_numpy(_data(5)[0]))
    assert not bank.is_current()
    classifiers[2].load_state_dict(classifiers[0].state_dict())
    assert not bank.is_current()


@pytest.mark.parametrize("seed", SEEDS)
def test_indicator_features_scaled_and_the_rest_raw(seed):
    """separate_indicators=True: the decision values are scikit-learn's for the SVM fitted with the indicator column
    divided by sqrt(gamma / 25) and the others raw, gamma being scikit-learn's "scale" over the others, before and
    after a state-dict round trip, for one- and two-class fits; without an indicator the raw classifier's."""
    idx = (0, 3, 5)
    pos, neg, query = _data(seed)
    raw = InitiationClassifier(idx).fit_one_class(torch.from_numpy(pos))  # no 0/1 feature: the raw classifier
    sk_raw = OneClassSVM(kernel="rbf", nu=0.1, gamma="scale").fit(_features(pos, idx))
    _check_against(raw, sk_raw, query, idx, positive_label=1)
    pos[:, 5] = (pos[:, 5] > 0).astype(np.float32)  # an indicator feature among the continuous ones
    neg[:, 5] = (neg[:, 5] > 0).astype(np.float32)
    for two_class in (False, True):
        clf = InitiationClassifier(idx)
        x = np.concatenate([_features(pos, idx), _features(neg, idx)]) if two_class else _features(pos, idx)
        gamma = 1.0 / (2 * x[:, :2].var())
        scale = np.array([1.0, 1.0, np.sqrt(gamma / 25.0)])
        if two_class:
            clf.fit_two_class(torch.from_numpy(pos), torch.from_numpy(neg))
            y = np.r_[np.ones(len(pos), dtype=int), np.zeros(len(neg), dtype=int)]
            sk = SVC(kernel="rbf", gamma=gamma, class_weight="balanced").fit(x / scale, y)
        else:
            clf.fit_one_class(torch.from_numpy(pos))
            sk = OneClassSVM(kernel="rbf", nu=0.1, gamma=gamma).fit(x / scale)
        np.testing.assert_allclose(clf.feature_scale.numpy(), scale, rtol=1e-6)
        expected = sk.decision_function(_features(query, idx) / scale)
        for c in (clf, _roundtrip(clf, idx, nu=0.1)):
            got = c.decision_function(torch.from_numpy(query)).double().numpy()
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)


def test_old_state_dict_without_scales_loads_with_unit_scales():
    pos, _, query = _data(0)
    clf = InitiationClassifier((0, 1), separate_indicators=False).fit_one_class(torch.from_numpy(pos))
    state = {k: v for k, v in clf.state_dict().items() if k != "feature_scale"}
    fresh = InitiationClassifier((0, 1))
    fresh.load_state_dict(state)
    assert torch.equal(fresh.feature_scale, torch.ones(2))
    q = torch.from_numpy(query)
    assert torch.equal(fresh.decision_function(q), clf.decision_function(q))


def test_key_aware_set_separates_has_key():
    """Issue 21: a one-class set fitted on Four Rooms states holding the key, around the lock, accepts at least 80%
    of them and at most 5% of the same positions without the key (x, y, has_key features)."""
    from torchrl_dsc.envs import task_info

    info = task_info("four_rooms_key")
    assert info.classifier_indices == (0, 1, 2)
    lock = info.map.lock
    g = torch.Generator().manual_seed(0)
    obs = torch.zeros(200, info.obs_dim)
    obs[:, :2] = torch.as_tensor(lock, dtype=torch.float32) + torch.randn(200, 2, generator=g) * 1.0
    obs[:, 2] = 1.0
    clf = InitiationClassifier(info.classifier_indices).fit_one_class(obs)
    with_key = clf(obs).float().mean()
    without = obs.clone()
    without[:, 2] = 0.0
    assert with_key >= 0.8
    assert clf(without).float().mean() <= 0.05
    # the raw features (the original code's classifier) cannot see the key
    raw = InitiationClassifier(info.classifier_indices, separate_indicators=False).fit_one_class(obs)
    assert raw(without).float().mean() > 0.5
