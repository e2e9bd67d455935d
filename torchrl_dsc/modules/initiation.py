"""Initiation set classifiers: fitted with scikit-learn, evaluated in torch (paper section 3.3, appendix A.7)."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from torchrl_dsc._utils import feature_columns
from torchrl_dsc.modules._utils import resize_buffers_for_load

__all__ = ["ClassifierBank", "InitiationClassifier", "NotFittedError", "rbf_decision"]

log = logging.getLogger(__name__)

_UNFITTED, _ONE_CLASS, _TWO_CLASS = 0, 1, 2
_KIND_NAMES = {_UNFITTED: "unfitted", _ONE_CLASS: "one-class", _TWO_CLASS: "two-class"}


def rbf_decision(features: torch.Tensor, support_vectors: torch.Tensor, neg_weights: torch.Tensor,
                 dual_coef: torch.Tensor, intercept: torch.Tensor) -> torch.Tensor:
    """The decision values of ``K`` RBF support-vector machines: the one implementation of membership.

    ``dec_k(x) = sum_i dual_coef[k, i] * exp(sum_j neg_weights[k, j] * (x_j - sv[k, i, j])**2) + intercept[k]``,
    with ``neg_weights = -gamma_k / scale_kj**2``.

    Args:
        features: ``[..., f]`` the observation entries the machines read.
        support_vectors: ``[K, n_sv, f]`` (a machine with fewer vectors is padded; a padded vector has a zero dual
            coefficient, so it adds exactly 0).
        neg_weights: ``[K, f]``; dual_coef: ``[K, n_sv]``; intercept: ``[K]``.

    Returns:
        ``[..., K]`` in the parameters' dtype. The weighted squared distances are summed feature by feature from
        exact differences (no ``|x|^2 - 2 x.v + |v|^2`` cancellation, and no ``[..., K, n_sv, f]`` temporary).

    Examples:
        >>> import torch
        >>> sv = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]], dtype=torch.float64)  # one machine, two vectors
        >>> f64 = dict(dtype=torch.float64)
        >>> dec = rbf_decision(torch.tensor([[0.0, 0.0]]), sv, torch.tensor([[-1.0, -1.0]], **f64),
        ...                    torch.tensor([[1.0, 1.0]], **f64), torch.tensor([-1.0], **f64))
        >>> round(float(dec), 4)  # exp(0) + exp(-1) - 1
        0.3679
    """
    x = features.to(support_vectors.dtype)
    sq = torch.zeros((), dtype=x.dtype, device=x.device)
    for j in range(support_vectors.shape[-1]):
        d = x[..., j, None, None] - support_vectors[:, :, j]  # [..., K, n_sv]
        sq = sq + d * d * neg_weights[:, j, None]
    return (torch.exp(sq) * dual_coef).sum(-1) + intercept


class NotFittedError(RuntimeError):
    """Raised when an unfitted :class:`InitiationClassifier` is evaluated."""


class InitiationClassifier(nn.Module):
    """An option's initiation set I_o as an RBF support-vector machine over chosen observation entries.

    The classifier is fitted with scikit-learn, as in the paper (appendix A.7): a ``OneClassSVM`` around the
    positive states (:meth:`fit_one_class`, used after the gestation period), or a class-balanced two-class ``SVC``
    of positives against negatives (:meth:`fit_two_class`, the refinement of the initiation period). It is then
    evaluated in torch from the fitted parameters (support vectors, dual coefficients, intercept and the ``gamma``
    that ``"scale"`` resolved to at fit time), batched and on any device. Everything fitted lives in buffers, so
    ``state_dict()`` holds plain tensors and a reloaded classifier gives identical decisions.

    With ``separate_indicators=True`` (the default) an *indicator* feature (every fitted value exactly 0 or 1, such
    as Four Rooms' ``has_key``) is made decisive: it is scaled so that states differing only in it lie
    ``indicator_separation`` (25) RBF widths apart (a kernel factor of ``exp(-25)``), so a set fitted with the key
    never holds the same positions without it (paper Figure 2). The other features keep their raw units and
    ``gamma="scale"`` resolves, as scikit-learn's, to ``1 / (n * X.var())`` over them alone, so a task without
    indicators gets exactly the original code's classifier. The scales are stored with the support vectors
    (``feature_scale``, in the state dict) and applied in torch at evaluation. With ``separate_indicators=False``
    every feature is raw, as in the original code (whose ``gamma="scale"`` then mixes the 0/1 feature into X.var(),
    and whose sets ignore it).

    Membership follows scikit-learn's ``predict``: a one-class SVM accepts ``decision >= 0``, a two-class SVM
    ``decision > 0``. The signed decision value (positive inside) is what the dense option reward of Eq. 5 uses.

    Documented behaviours: evaluating an unfitted classifier raises :class:`NotFittedError`; fitting on no
    points, or on points with NaN or inf, raises ``ValueError``; :meth:`fit_two_class` without negatives falls back
    to a one-class fit on the positives (logged), since no two-class boundary exists.

    Args:
        feature_indices: the observation entries the classifier looks at (e.g. ``(0, 1)`` for x, y).
        nu: the one-class SVM's ``nu`` in (0, 1] (original code: 0.1).
        gamma: RBF width, a positive float or ``"scale"`` (resolved at fit time as scikit-learn's
            ``1 / (n * X.var())``, over the non-indicator features when ``separate_indicators``).
        separate_indicators: make 0/1 indicator features decisive (see above).
        indicator_separation: ``gamma * (difference / scale)^2`` of a flipped indicator.

    Examples:
        >>> import torch
        >>> clf = InitiationClassifier(feature_indices=(0, 1))
        >>> g = torch.Generator().manual_seed(0)
        >>> _ = clf.fit_one_class(torch.randn(40, 6, generator=g) * 0.3)
        >>> obs = torch.tensor([[0.0, 0.0, 0, 0, 0, 0], [5.0, 5.0, 0, 0, 0, 0]])
        >>> clf(obs).tolist()
        [True, False]
        >>> clf.decision_function(obs).shape
        torch.Size([2])
    """

    feature_indices: torch.Tensor
    support_vectors: torch.Tensor
    feature_scale: torch.Tensor
    dual_coef: torch.Tensor
    intercept: torch.Tensor
    resolved_gamma: torch.Tensor
    kind: torch.Tensor

    def __init__(self, feature_indices: Sequence[int], nu: float = 0.1, gamma: float | str = "scale",
                 separate_indicators: bool = True, indicator_separation: float = 25.0) -> None:
        super().__init__()
        feature_indices = tuple(int(i) for i in feature_indices)
        if not feature_indices:
            raise ValueError("InitiationClassifier: feature_indices must name at least one observation entry")
        if not 0.0 < float(nu) <= 1.0:
            raise ValueError(f"InitiationClassifier: nu must lie in (0, 1], got {nu}")
        if not (gamma == "scale" or (isinstance(gamma, (int, float)) and gamma > 0)):
            raise ValueError(f"InitiationClassifier: gamma must be 'scale' or a positive number, got {gamma!r}")
        if not (isinstance(indicator_separation, (int, float)) and indicator_separation > 0):
            raise ValueError(f"InitiationClassifier: indicator_separation must be a positive number, got "
                             f"{indicator_separation!r}")
        self.nu = float(nu)
        self.gamma = gamma
        self.separate_indicators = bool(separate_indicators)
        self.indicator_separation = float(indicator_separation)
        n = len(feature_indices)
        self.register_buffer("feature_indices", torch.tensor(feature_indices, dtype=torch.long))
        self.register_buffer("support_vectors", torch.zeros(0, n))  # in the raw features' units
        self.register_buffer("feature_scale", torch.ones(n))  # each feature's divisor inside the RBF kernel
        self.register_buffer("dual_coef", torch.zeros(0))
        self.register_buffer("intercept", torch.zeros(()))
        self.register_buffer("resolved_gamma", torch.zeros(()))
        self.register_buffer("kind", torch.tensor(_UNFITTED, dtype=torch.long))
        #: this classifier's version: bumped by every fit and ``load_state_dict`` (a :class:`ClassifierBank` built
        #: from an older version is stale, see :meth:`ClassifierBank.is_current`)
        self.revision = 0
        self.register_load_state_dict_pre_hook(_resize_for_load)
        self.register_load_state_dict_post_hook(_bump_revision)

    # ------------------------------------------------------------------ fitting
    @property
    def is_fitted(self) -> bool:
        return int(self.kind) != _UNFITTED

    @property
    def kind_name(self) -> str:
        return _KIND_NAMES[int(self.kind)]

    @property
    def n_features(self) -> int:
        return int(self.feature_indices.numel())

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """The entries of ``obs`` (``[..., obs_dim]``) that the classifier uses, ``[..., n_features]``."""
        return obs[..., self.feature_indices.to(obs.device)]

    def _as_points(self, points: torch.Tensor | np.ndarray, what: str) -> np.ndarray:
        x = torch.as_tensor(points).detach().to("cpu", torch.float64)
        if x.ndim != 2:
            raise ValueError(
                f"InitiationClassifier: {what} must be a 2-d [n, obs_dim] array, got shape {tuple(x.shape)}"
            )
        if x.shape[-1] != self.n_features:
            x = self.features(x)
        points = x.numpy()
        if points.shape[0] == 0:
            raise ValueError(f"InitiationClassifier: no {what} to fit on")
        if not np.isfinite(points).all():
            bad = int((~np.isfinite(points)).any(-1).sum())
            raise ValueError(f"InitiationClassifier: {bad} of the {points.shape[0]} {what} contain NaN or inf")
        return points

    def _scaled(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float | str]:
        """``(z, scale, gamma)``: the points scikit-learn fits (``z = x / scale``) and the gamma to fit with."""
        n = x.shape[1]
        indicator = ((x == 0.0) | (x == 1.0)).all(0) if self.separate_indicators else np.zeros(n, dtype=bool)
        if not indicator.any():
            return x, np.ones(n), self._sk_gamma(x)
        rest = x[:, ~indicator]
        if self.gamma != "scale":
            gamma = float(self.gamma)
        elif rest.size and rest.var() > 0:
            gamma = 1.0 / (rest.shape[1] * rest.var())
        else:
            gamma = 1.0
        # a flipped indicator adds gamma * (1 / scale)^2 = indicator_separation to the kernel's exponent
        scale = np.where(indicator, np.sqrt(gamma / self.indicator_separation), 1.0)
        return x / scale, scale, gamma

    def _store(self, svm, scale: np.ndarray, gamma: float | str, kind: int) -> None:
        resolved = getattr(svm, "_gamma", None)
        if resolved is None:  # pragma: no cover - scikit-learn always sets it
            resolved = float(gamma)
        device = self.support_vectors.device
        # support vectors back in raw units: the kernel divides each difference by the feature's scale
        sv = svm.support_vectors_ * scale
        self.support_vectors = torch.as_tensor(sv, dtype=torch.float32, device=device)
        self.feature_scale = torch.as_tensor(scale, dtype=torch.float32, device=device)
        self.dual_coef = torch.as_tensor(svm.dual_coef_[0], dtype=torch.float32, device=device)
        self.intercept = torch.as_tensor(float(svm.intercept_[0]), dtype=torch.float32, device=device)
        self.resolved_gamma = torch.as_tensor(float(resolved), dtype=torch.float32, device=device)
        self.kind = torch.tensor(kind, dtype=torch.long, device=device)
        self.revision += 1

    def _sk_gamma(self, x: np.ndarray) -> float | str:
        if self.gamma == "scale" and x.shape[0] > 0 and x.var() == 0:
            # scikit-learn would divide by zero on identical points; any width then describes one point.
            return 1.0
        return self.gamma

    def fit_one_class(self, positives: torch.Tensor | np.ndarray) -> InitiationClassifier:
        """Fit ``OneClassSVM(kernel="rbf", nu, gamma)`` on positive states (full observations or features)."""
        from sklearn.svm import OneClassSVM

        z, scale, gamma = self._scaled(self._as_points(positives, "positive states"))
        svm = OneClassSVM(kernel="rbf", nu=self.nu, gamma=gamma).fit(z)
        self._store(svm, scale, gamma, _ONE_CLASS)
        return self

    def fit_two_class(
        self,
        positives: torch.Tensor | np.ndarray,
        negatives: torch.Tensor | np.ndarray | None,
        refit_one_class: bool = False,
    ) -> InitiationClassifier:
        """Fit a class-balanced ``SVC(kernel="rbf", gamma)`` of positives (label 1) against negatives (label 0).

        Without negatives no two-class boundary exists: the classifier is refitted as a one-class SVM on the
        positives instead (logged at INFO level).

        With ``refit_one_class=True`` (what the original code does after its initiation period) the SVC only
        selects the positives it classifies as positive and a one-class SVM is fitted around those: an RBF SVC
        whose intercept is positive calls every state far from all data "inside", which would make an initiation
        set unbounded; the one-class refit keeps it around the data.
        """
        from sklearn.svm import SVC

        pos = self._as_points(positives, "positive states")
        if negatives is None or len(negatives) == 0:
            log.info("InitiationClassifier: no negative states; refitting a one-class SVM on %d positives", len(pos))
            return self.fit_one_class(pos)
        neg = self._as_points(negatives, "negative states")
        z, scale, gamma = self._scaled(np.concatenate([pos, neg]))
        y = np.concatenate([np.ones(len(pos), dtype=int), np.zeros(len(neg), dtype=int)])
        svm = SVC(kernel="rbf", gamma=gamma, class_weight="balanced").fit(z, y)
        if refit_one_class:
            kept = pos[svm.predict(z[: len(pos)]) == 1]
            if len(kept) == 0:
                log.info("InitiationClassifier: the SVC rejects every positive; refitting on all %d", len(pos))
                kept = pos
            return self.fit_one_class(kept)
        self._store(svm, scale, gamma, _TWO_CLASS)
        return self

    # --------------------------------------------------------------- evaluation
    def decision_function(self, obs: torch.Tensor) -> torch.Tensor:
        """Signed decision value (scikit-learn's ``decision_function``) for ``obs`` ``[..., obs_dim]``: ``[...]`` in
        ``obs``'s floating dtype (float32 for integer input), computed in double precision by :func:`rbf_decision`."""
        if not self.is_fitted:
            raise NotFittedError("InitiationClassifier: evaluated before fit_one_class / fit_two_class")
        sv, neg_weights, coef, intercept = self.parameters64()
        dec = rbf_decision(self.features(obs).to(sv.device), sv, neg_weights, coef, intercept)[..., 0]
        return dec.to(obs.device, obs.dtype if obs.is_floating_point() else torch.float32)

    def parameters64(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The fitted machine as :func:`rbf_decision`'s arguments for ``K = 1``, in float64: ``(support_vectors
        [1, n_sv, f], neg_weights [1, f], dual_coef [1, n_sv], intercept [1])``."""
        d = torch.float64
        neg_weights = -self.resolved_gamma.to(d) / self.feature_scale.to(d).square()
        return (self.support_vectors.to(d)[None], neg_weights[None], self.dual_coef.to(d)[None],
                self.intercept.to(d).reshape(1))

    @property
    def two_class(self) -> bool:
        """Whether membership is ``decision > 0`` (a two-class SVC, as its ``predict``) rather than ``>= 0``."""
        return int(self.kind) == _TWO_CLASS

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Membership ``I_o(obs)``: a bool tensor ``[...]`` (one-class: ``decision >= 0``; two-class: ``> 0``)."""
        dec = self.decision_function(obs)
        return dec > 0 if self.two_class else dec >= 0

    def extra_repr(self) -> str:
        return (
            f"features={self.feature_indices.tolist()}, nu={self.nu}, gamma={self.gamma!r}, "
            f"separate_indicators={self.separate_indicators}, "
            f"kind={self.kind_name}, n_support={self.support_vectors.shape[0]}"
        )


def _resize_for_load(module: InitiationClassifier, state_dict: dict, prefix: str, *args) -> None:
    # A fitted classifier's buffers change shape with the number of support vectors: resize before loading.
    resize_buffers_for_load(module, state_dict, prefix, ("support_vectors", "dual_coef", "feature_indices"))
    if prefix + "feature_scale" not in state_dict and prefix + "support_vectors" in state_dict:
        # written before indicator features were scaled: unit scales give the same decisions
        state_dict[prefix + "feature_scale"] = torch.ones(state_dict[prefix + "feature_indices"].numel())


def _bump_revision(module: InitiationClassifier, incompatible_keys) -> None:
    module.revision += 1


class ClassifierBank:
    """Membership of many fitted :class:`InitiationClassifier` at once: one :func:`rbf_decision` call.

    The classifiers' support vectors are stacked (zero-padded to the largest count), which turns ``K`` small kernel
    evaluations into one ``[..., K, n_sv]`` computation in float64: the arithmetic of each classifier's own
    :meth:`InitiationClassifier.decision_function` (equal to float64 rounding). All classifiers must look at the same
    observation entries.

    A bank is a snapshot of its classifiers: after one is refitted or reloaded, :meth:`is_current` is False and a new
    bank must be built (:meth:`OptionSet.refresh <torchrl_dsc.modules.OptionSet.refresh>` does it).

    Args:
        classifiers: fitted classifiers over the same ``feature_indices``.

    Examples:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> a = InitiationClassifier((0, 1)).fit_one_class(torch.randn(30, 2, generator=g))
        >>> b = InitiationClassifier((0, 1)).fit_one_class(torch.randn(30, 2, generator=g) + 4.0)
        >>> bank = ClassifierBank([a, b])
        >>> obs = torch.tensor([[0.0, 0.0], [4.0, 4.0]])
        >>> bank(obs).tolist() == torch.stack([a(obs), b(obs)], -1).tolist()
        True
        >>> _ = b.fit_one_class(torch.randn(30, 2, generator=g))
        >>> bank.is_current()
        False
    """

    def __init__(self, classifiers: Sequence[InitiationClassifier]) -> None:
        if not classifiers:
            raise ValueError("ClassifierBank: no classifiers")
        for clf in classifiers:
            if not clf.is_fitted:
                raise NotFittedError("ClassifierBank: every classifier must be fitted")
        idx = classifiers[0].feature_indices
        if any(not torch.equal(c.feature_indices, idx) for c in classifiers):
            raise ValueError("ClassifierBank: the classifiers look at different observation entries")
        self.classifiers = list(classifiers)
        self.revisions = [c.revision for c in classifiers]
        self.columns = feature_columns(idx.tolist())
        parts = [c.parameters64() for c in classifiers]
        n_sv = max(p[0].shape[1] for p in parts)
        sv = parts[0][0].new_zeros(len(parts), n_sv, idx.numel())
        coef = parts[0][0].new_zeros(len(parts), n_sv)
        for i, (v, _, c, _) in enumerate(parts):
            sv[i, : v.shape[1]] = v[0]
            coef[i, : c.shape[1]] = c[0]
        self.support_vectors, self.dual_coef = sv, coef  # [K, n_sv, f], [K, n_sv]
        self.neg_weights = torch.cat([p[1] for p in parts])  # [K, f]
        self.intercept = torch.cat([p[3] for p in parts])  # [K]
        self.two_class = torch.tensor([c.two_class for c in classifiers], device=sv.device)  # [K]

    def is_current(self) -> bool:
        """Whether no classifier was refitted or reloaded since the bank was built."""
        return all(c.revision == r for c, r in zip(self.classifiers, self.revisions))

    def decision_function(self, obs: torch.Tensor) -> torch.Tensor:
        """Every classifier's decision value, ``[..., K]`` float64 on the bank's device."""
        x = obs[..., self.columns].to(self.support_vectors.device)
        return rbf_decision(x, self.support_vectors, self.neg_weights, self.dual_coef, self.intercept)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """Membership of every classifier, ``[..., K]`` bool on ``obs``'s device (one-class: ``>= 0``;
        two-class: ``> 0``)."""
        dec = self.decision_function(obs)
        return torch.where(self.two_class, dec > 0, dec >= 0).to(obs.device)
