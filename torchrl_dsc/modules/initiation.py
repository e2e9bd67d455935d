"""Initiation set classifiers: fitted with scikit-learn, evaluated in torch (paper section 3.3, appendix A.7)."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from torchrl_dsc._utils import feature_columns
from torchrl_dsc.modules._utils import resize_buffers_for_load

__all__ = ["ClassifierBank", "InitiationClassifier", "NotFittedError"]

log = logging.getLogger(__name__)

_NUMPY_FLOATS = (torch.float32, torch.float64, torch.float16)  # the float dtypes numpy holds

_UNFITTED, _ONE_CLASS, _TWO_CLASS = 0, 1, 2
_KIND_NAMES = {_UNFITTED: "unfitted", _ONE_CLASS: "one-class", _TWO_CLASS: "two-class"}


def _row_kernel(x: np.ndarray, columns, planes: np.ndarray, neg_weights: np.ndarray) -> np.ndarray:
    """``exp(-gamma sum_j (x[columns][j] - v_j)^2 / s_j^2)`` for each column ``v`` of ``planes`` ``[f, M]``, in double
    precision, for one numpy observation ``x``; ``neg_weights`` ``[f, M]`` holds ``-gamma / s_j^2``. The weighted
    squares are summed feature by feature, in order (the arithmetic :meth:`ClassifierBank.rows_membership` repeats
    over rows)."""
    d = planes - x[columns][:, None]  # [f, M]
    d *= d
    d *= neg_weights
    sq = d[0]
    for i in range(1, len(d)):
        sq = sq + d[i]
    return np.exp(sq, out=sq)


class NotFittedError(RuntimeError):
    """Raised when an unfitted :class:`InitiationClassifier` is evaluated."""


def _squared_distances(x: torch.Tensor, planes: torch.Tensor | Sequence[torch.Tensor]) -> torch.Tensor:
    """``||x - v||^2`` for every point ``v``: ``x`` ``[..., f]``, ``planes`` ``[f, M]`` (column m is point m; or
    its ``f`` rows as a list, which saves an indexing call per feature); returns ``[..., M]``.

    Summed feature by feature from exact differences (no ``|x|^2 - 2 x.v + |v|^2`` cancellation), which is ~3x
    faster than reducing a ``[..., M, f]`` tensor over its small last axis.
    """
    sq = None
    for j, plane in enumerate(planes):
        d = x[..., j : j + 1] - plane
        sq = d * d if sq is None else sq.addcmul_(d, d)
    return sq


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
        #: bumped whenever the fitted parameters may change (fit, load_state_dict, .to()): ClassifierBank's cache key
        self.revision = 0

    #: bumped with any classifier's revision: one number that says whether any classifier changed (OptionSet's
    #: cached masks)
    changes = 0

    def _bump(self) -> None:
        self.revision += 1
        InitiationClassifier.changes += 1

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
        x = x.numpy()
        if x.shape[0] == 0:
            raise ValueError(f"InitiationClassifier: no {what} to fit on")
        if not np.isfinite(x).all():
            bad = int((~np.isfinite(x)).any(-1).sum())
            raise ValueError(f"InitiationClassifier: {bad} of the {x.shape[0]} {what} contain NaN or inf")
        return x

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
        self._bump()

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
        """Signed decision value (scikit-learn's ``decision_function``) for ``obs`` ``[..., obs_dim]``."""
        if not self.is_fitted:
            raise NotFittedError("InitiationClassifier: evaluated before fit_one_class / fit_two_class")
        scale = self.feature_scale
        x = self.features(obs).to(self.support_vectors) / scale  # to the classifier's dtype and device
        sq = _squared_distances(x, (self.support_vectors / scale).T)  # [..., n_sv]
        return (torch.exp(-self.resolved_gamma * sq) @ self.dual_coef + self.intercept).to(obs.device)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Membership ``I_o(obs)``: a bool tensor ``[...]``."""
        dec = self.decision_function(obs)
        return dec > 0 if int(self.kind) == _TWO_CLASS else dec >= 0

    # ------------------------------------------------------------ state dict
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A fitted classifier's buffers change shape with the number of support vectors: resize before loading.
        resize_buffers_for_load(self, state_dict, prefix, ("support_vectors", "dual_coef", "feature_indices"))
        if prefix + "feature_scale" not in state_dict and prefix + "support_vectors" in state_dict:
            # written before indicator features were scaled: unit scales give the same decisions
            state_dict[prefix + "feature_scale"] = torch.ones(state_dict[prefix + "feature_indices"].numel())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._bump()

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        self._bump()
        return out

    def extra_repr(self) -> str:
        return (
            f"features={self.feature_indices.tolist()}, nu={self.nu}, gamma={self.gamma!r}, "
            f"separate_indicators={self.separate_indicators}, "
            f"kind={self.kind_name}, n_support={self.support_vectors.shape[0]}"
        )


class ClassifierBank:
    """Membership of many fitted :class:`InitiationClassifier` at once: one batched RBF evaluation.

    The classifiers' support vectors are stacked (zero-padded to the largest count; a padded vector has a zero
    dual coefficient, so it adds exactly 0), which turns ``K`` small kernel evaluations into one
    ``[..., K, n_sv]`` computation. Decisions equal each classifier's own :meth:`InitiationClassifier.forward`
    (same arithmetic, to float rounding). All classifiers must look at the same observation entries.

    A bank is a snapshot: :meth:`matches` says whether it still describes a list of classifiers (none refitted,
    reloaded or replaced since), which :class:`~torchrl_dsc.modules.OptionSet` uses to rebuild it only when needed.

    Examples:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> a = InitiationClassifier((0, 1)).fit_one_class(torch.randn(30, 2, generator=g))
        >>> b = InitiationClassifier((0, 1)).fit_one_class(torch.randn(30, 2, generator=g) + 4.0)
        >>> bank = ClassifierBank([a, b])
        >>> obs = torch.tensor([[0.0, 0.0], [4.0, 4.0]])
        >>> bank(obs).tolist() == torch.stack([a(obs), b(obs)], -1).tolist()
        True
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
        self.key = self._key(classifiers)
        self._classifiers = list(classifiers)
        ref = classifiers[0].support_vectors
        n_sv = max(c.support_vectors.shape[0] for c in classifiers)
        k, f = len(classifiers), idx.numel()
        sv = ref.new_zeros(k, n_sv, f)
        coef = ref.new_zeros(k, n_sv)
        for i, c in enumerate(classifiers):
            m = c.support_vectors.shape[0]
            sv[i, :m] = c.support_vectors
            coef[i, :m] = c.dual_coef
        scales = torch.stack([c.feature_scale.to(ref) for c in classifiers])  # [K, f]
        self.feature_indices = idx
        self._columns = feature_columns(idx.tolist())
        self.support_vectors = sv  # [K, n_sv, f]
        self.dual_coef = coef  # [K, n_sv]
        self.gamma = torch.stack([c.resolved_gamma for c in classifiers]).to(ref)  # [K]
        self.intercept = torch.stack([c.intercept for c in classifiers]).to(ref)  # [K]
        self.two_class = torch.stack([c.kind for c in classifiers]) == _TWO_CLASS  # [K]
        # Feature-major layout for decision_function: one [K * n_sv] plane per feature.
        self._sv_planes = list(sv.permute(2, 0, 1).reshape(f, k * n_sv).contiguous())
        # -gamma_k / scale_kj^2 for each feature j and support vector of classifier k: [f, K * n_sv]
        neg_weights = (-self.gamma[:, None] / scales.square()).T.repeat_interleave(n_sv, dim=1).contiguous()
        self._neg_weights = list(neg_weights)
        # membership: one comparison when every classifier is of one kind (>= 0 one-class, > 0 two-class)
        kinds = set(self.two_class.tolist())
        self._uniform_two_class = kinds.pop() if len(kinds) == 1 else None
        # One observation on the CPU (the one-env collector's, at every step) is evaluated in numpy in double
        # precision (row_membership): ten numpy calls on [K * n_sv] arrays instead of a dozen torch calls, each of
        # which costs more than its arithmetic.
        self._row = None
        if sv.device.type == "cpu":
            neg_w64 = (-self.gamma.double()[:, None] / scales.double().square()).T.repeat_interleave(n_sv, dim=1)
            self._row = (feature_columns(idx.tolist()), sv.reshape(k * n_sv, f).T.double().contiguous().numpy(),
                         neg_w64.contiguous().numpy(), coef.double().numpy(), self.intercept.double().numpy(),
                         self.two_class.numpy().copy())
        self._one: dict[int, tuple] = {}  # row_member's per-classifier parameters, made on first use

    @staticmethod
    def _key(classifiers: Sequence[InitiationClassifier]) -> tuple:
        # Each classifier and its revision (bumped by every fit, load_state_dict and device move). The bank keeps
        # the classifiers alive (self._classifiers), so an id cannot be reused by another object.
        return tuple((id(c), c.revision) for c in classifiers)

    def matches(self, classifiers: Sequence[InitiationClassifier]) -> bool:
        """Whether the bank still equals these classifiers (same objects, none refitted, reloaded or moved)."""
        return self._key(classifiers) == self.key

    def decision_function(self, obs: torch.Tensor) -> torch.Tensor:
        """Every classifier's decision value, ``[..., K]``."""
        x = obs[..., self._columns]
        sv = self.support_vectors
        if x.dtype != sv.dtype or x.device != sv.device:
            x = x.to(sv)  # to the bank's device
        sq = None  # -gamma * the scaled squared distance, summed feature by feature: [..., K * n_sv]
        for j, (plane, w) in enumerate(zip(self._sv_planes, self._neg_weights)):
            d = x[..., j : j + 1] - plane
            sq = d * d * w if sq is None else sq.addcmul_(d * d, w)
        kernel = torch.exp(sq).unflatten(-1, self.dual_coef.shape)  # [..., K, n_sv]
        return (kernel * self.dual_coef).sum(-1) + self.intercept

    def _accepts_row(self, obs: torch.Tensor) -> bool:
        # one observation ([obs_dim] or [1, obs_dim]) numpy can hold, on the CPU, without gradient
        return (self._row is not None and obs.is_cpu and not obs.requires_grad and obs.dtype in _NUMPY_FLOATS
                and obs.dim() <= 2 and obs.numel() == obs.shape[-1])

    def row_membership(self, obs: torch.Tensor) -> np.ndarray | None:
        """Membership of every classifier for one observation (``obs`` ``[obs_dim]`` or ``[1, obs_dim]``, float16,
        float32 or float64, on the CPU, no gradient) as a numpy bool array ``[K]``; None for any other input (use
        :meth:`__call__`).

        The decision values are taken in double precision from the bank's parameters, so they are at least as close
        to scikit-learn's ``decision_function`` as the float32 :meth:`__call__`; the two memberships can differ only
        for a state whose decision value lies within float32 rounding of the boundary. :meth:`rows_membership` (many
        rows) and :meth:`row_member` (one classifier) give the same memberships, bit for bit: the three run the same
        elementwise arithmetic in the same order (the squared distance summed feature by feature, then each
        classifier's kernel sum over its padded ``n_sv`` support vectors, whose padding has coefficient 0).
        """
        if not self._accepts_row(obs):
            return None
        columns, planes, neg_weights, coef, intercept, _ = self._row
        kernel = _row_kernel(obs.numpy().reshape(-1), columns, planes, neg_weights).reshape(coef.shape)  # [K, n_sv]
        kernel *= coef
        return self._inside(kernel.sum(-1) + intercept)

    def rows_membership(self, obs: torch.Tensor) -> np.ndarray | None:
        """:meth:`row_membership` of each row of ``obs`` ``[B, obs_dim]`` at once, ``[B, K]``, equal to it bit for
        bit (the one-env collector computes a batch's masks this way); None where :meth:`row_membership` would
        decline a row, or for another shape."""
        if self._row is None or not obs.is_cpu or obs.requires_grad or obs.dtype not in _NUMPY_FLOATS \
                or obs.dim() != 2:
            return None
        # (_row_kernel's arithmetic with a leading batch dimension; keep the two in step: tests/modules/
        # test_initiation.py compares them bit for bit)
        columns, planes, neg_weights, coef, intercept, _ = self._row
        d = planes - obs.numpy()[:, columns][:, :, None]  # [B, f, K * n_sv]
        d *= d
        d *= neg_weights
        sq = d[:, 0]
        for i in range(1, d.shape[1]):
            sq = sq + d[:, i]
        kernel = np.exp(sq, out=sq).reshape(len(obs), *coef.shape)  # [B, K, n_sv]
        kernel *= coef
        return self._inside(kernel.sum(-1) + intercept)

    def row_member(self, obs: torch.Tensor, position: int) -> bool | None:
        """Whether the bank's ``position``-th classifier holds one observation: :meth:`row_membership`'s value in
        that column, bit for bit (the same arithmetic on that classifier's support vectors alone); None where
        :meth:`row_membership` would decline."""
        if not 0 <= position < len(self._classifiers):
            raise IndexError(f"ClassifierBank.row_member: position {position} in a bank of "
                             f"{len(self._classifiers)} classifiers")
        if not self._accepts_row(obs):
            return None
        return self._member64(obs.numpy().reshape(-1), position)

    def _member64(self, x: np.ndarray, position: int) -> bool:
        # row_member on a numpy observation [obs_dim] (the one-env collector's, straight from the simulation)
        one = self._one.get(position)
        if one is None:
            columns, planes, neg_weights, coef, intercept, two_class = self._row
            n = coef.shape[1]
            cols = slice(position * n, (position + 1) * n)
            one = self._one[position] = (columns, planes[:, cols].copy(), neg_weights[:, cols].copy(),
                                         coef[position].copy(), float(intercept[position]), bool(two_class[position]))
        columns, planes, neg_weights, coef, intercept, two_class = one
        kernel = _row_kernel(x, columns, planes, neg_weights)  # [n_sv]
        kernel *= coef
        dec = float(kernel.sum()) + intercept
        return dec > 0 if two_class else dec >= 0

    def _inside(self, dec: np.ndarray) -> np.ndarray:
        uniform = self._uniform_two_class
        if uniform is None:
            return np.where(self._row[5], dec > 0, dec >= 0)
        return dec > 0 if uniform else dec >= 0

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """Membership of every classifier, ``[..., K]`` (one-class: ``>= 0``; two-class: ``> 0``)."""
        dec = self.decision_function(obs)
        uniform = self._uniform_two_class
        inside = torch.where(self.two_class, dec > 0, dec >= 0) if uniform is None else dec > 0 if uniform else dec >= 0
        return inside if inside.device == obs.device else inside.to(obs.device)
