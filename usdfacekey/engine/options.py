"""How one job runs: the method's options and its named presets, in one place.

Every name a user can choose (methods, style models, weight models, rotation
blends, evaluation variants) is declared here once; the engine validates
against these tuples and the command line builds its ``choices`` from them.
This module is pure Python (no numpy), so the command line can read it
without loading the engine.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Mapping

#: ``transfer``: plain deformation transfer; ``styled``: the transfer moved by
#: the learned style field only; ``mapped``: style, then the blended mappings.
METHODS = ("mapped", "transfer", "styled")
#: The methods ``generate`` offers (``styled`` is an evaluation variant).
GENERATE_METHODS = ("mapped", "transfer")
#: Learned per-vertex style models (``style.py``).
STYLES = ("none", "gain", "linear", "affine", "onesided", "auto")
#: What automatic region weights compare (``weights.py``).
WEIGHT_MODELS = ("auto", "log", "source", "auto-r2")
#: How weights are bounded (``weights.bound_weights``).
WEIGHT_BOUNDS = ("clip", "simplex")
#: How rotations are blended (``mappings.PolarMappings.blend``).
ROTATION_BLENDS = ("slerp", "log")
#: What the blend shrinkage's cross-validation scores per region (``method._blend_shrinkage``):
#: ``"acting"``, the blended deformation gradients, each triangle's score shared among the
#: regions whose weights act on it through the soft memberships (``method._acting_shares``);
#: ``"gradients"``, the same per hard triangle region; ``"offsets"``, the solved offsets per vertex region.
BLEND_SCORES = ("acting", "gradients", "offsets")

#: tau of ``guards.change_gate``: a generated shape's change over its transfer
#: below ~2% of the shape's motion is treated as noise and shrunk toward 0
#: (chosen on split-a of the style pair and the random proxy; see benchmarks/bench_style.py).
DEFAULT_CHANGE_FLOOR = 0.02


@dataclass(frozen=True)
class StyleOptions:
    """Options of the learned style field (``style.fit_shrunk_style``); None keeps the fit's default."""

    smoothness: float | None = None
    prior: float | None = None
    pooling: float | None = None
    per_region: bool = True

    def fit_arguments(self) -> dict:
        """The keyword arguments of ``fit_shrunk_style`` that are set."""
        return {k: v for k, v in asdict(self).items() if k != "per_region" and v is not None}


@dataclass(frozen=True)
class MethodOptions:
    """Every choice of ``method.generate_shapes`` (checked on construction).

    Attributes
    ----------
    method : one of METHODS
    style : one of STYLES
        Learned per-vertex style field applied to the plain transfer; ``"auto"`` (the
        default) chooses gain / linear / one-sided (/ mirror) per region by grouped
        cross-validation (``style.learn_style``).
    style_options : StyleOptions
    weight_model : one of WEIGHT_MODELS
    weight_bound : one of WEIGHT_BOUNDS
    rotation_blend : one of ROTATION_BLENDS
    soft_rings : int >= 0
        Rings of diffusion of the region indicator across borders (0: hard regions).
    blend_shrink : bool
        Shrink the blend's change per region by leave-one-sample-out cross-validation.
    blend_scores : one of BLEND_SCORES
        With ``style="auto"``: what that cross-validation scores per region, the left-out
        samples' blended gradients credited to the regions whose weights act on each
        triangle (``"acting"``), the same per hard region (``"gradients"``: a border
        triangle moved by its neighbour's weights is its own region's evidence) or their
        solved offsets (``"offsets"``, which also carry the other regions' blends).
    change_floor : float >= 0
        Per-shape change gate (0: off).
    guard_flips : bool
        Blend generated shapes back toward their transfer around triangles they flip.
    repair_flips : bool
        Repair the triangles the plain transfer flips; False: the published transfer.
    contacts : bool
        Carry the source's lid and lip contacts over (``contacts.carry_contacts``):
        where the source closes a generated shape's eyes or lips (or the target
        crosses and the source does not), soft positional constraints in the final
        solve make the target close the same way. Off in the ``transfer`` and
        ``published`` presets (the baselines).
    localize : bool
        Every generated shape moves only where its source shape moves (through the
        correspondence) plus a smooth falloff, and not where the target's training
        shapes keep the target still; tiny offsets are exactly 0 (``locality.py``).
    localize_once : bool
        The mapped methods' final pass fades only their change to the (already localized)
        transfer, so the falloff band's weight applies once (False: the shape again, w^2 on
        the transfer there).
    confidence_fallback : bool
        Generated shapes whose cross-validated confidence predicts them worse than
        plain transfer move toward it, all the way from 5% worse (``confidence.py``).
    mirror : bool
        ``style="auto"``: let the style learned on one side teach the other through
        the target's own mirror symmetry (``symmetry.find_symmetry``).
    style_proxy : bool
        ``style="auto"`` on meshes of ``proxy.MIN_POINTS`` points or more: fit the style
        fields on a coarse proxy of about ``proxy.PROXY_POINTS`` nodes and lift them back
        (``proxy.py``); False fits them on every vertex. Smaller meshes are unaffected.
    support_blend : bool
        With ``localize``, on meshes of ``proxy.MIN_POINTS`` points or more: blend each
        expression's mappings only on the triangles with a corner in its locality support
        (``locality.support_weights`` > 0; beyond it the shape is the localized transfer
        anyway), the others keeping the styled base's own gradient; False blends everywhere.
        Smaller meshes are unaffected.
    """

    method: str = "mapped"
    style: str = "auto"
    style_options: StyleOptions = field(default_factory=StyleOptions)
    weight_model: str = "auto-r2"
    weight_bound: str = "clip"
    rotation_blend: str = "slerp"
    soft_rings: int = 2
    blend_shrink: bool = True
    blend_scores: str = "acting"
    change_floor: float = DEFAULT_CHANGE_FLOOR
    guard_flips: bool = True
    repair_flips: bool = True
    contacts: bool = True
    mirror: bool = True
    localize: bool = True
    localize_once: bool = True
    confidence_fallback: bool = True
    style_proxy: bool = True
    support_blend: bool = True

    def __post_init__(self):
        for name, allowed in (("method", METHODS), ("style", STYLES), ("weight_model", WEIGHT_MODELS),
                              ("weight_bound", WEIGHT_BOUNDS), ("rotation_blend", ROTATION_BLENDS),
                              ("blend_scores", BLEND_SCORES)):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name.replace('_', ' ')} must be one of {allowed}, got {value!r}")
        if isinstance(self.style_options, Mapping):   # a plain dict is accepted and frozen
            object.__setattr__(self, "style_options", StyleOptions(**self.style_options))
        if not isinstance(self.soft_rings, int) or self.soft_rings < 0:
            raise ValueError(f"soft rings must be a whole number >= 0, got {self.soft_rings!r}")
        if not self.change_floor >= 0:
            raise ValueError(f"change floor must be >= 0, got {self.change_floor!r}")
        for name in ("style_proxy", "support_blend"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name.replace('_', ' ')} must be true or false, got {getattr(self, name)!r}")

    def as_dict(self) -> dict:
        """JSON-able: every option by name (``style_options`` nested)."""
        return asdict(self)

    def with_(self, **changes) -> "MethodOptions":
        """A copy with ``changes`` (checked again)."""
        return replace(self, **changes)

    @classmethod
    def default(cls) -> "MethodOptions":
        """What ``generate`` writes: style, mapped blend, shrinkage and guards."""
        return cls()

    @classmethod
    def transfer(cls) -> "MethodOptions":
        """Plain deformation transfer (with the flip repair, as ``generate --method transfer``)."""
        return cls(method="transfer", contacts=False)

    @classmethod
    def published(cls) -> "MethodOptions":
        """The published method with the locality rule every method has: ``paper()`` plus ``localize``.

        Inside the mask the arithmetic is the paper's: the mappings G = T S^-1 of the
        (localized) transfer, NNLS weights on hard regions, slerp, no style, shrinkage,
        guards or flip repair; a training shape with weight 1 on itself is the artist's
        where the mask is 1. Outside it a shape moves only where its source moves
        (``locality.py``), so the ``rest`` region stays within the zero shape's error.
        The blend acts on every triangle on dense meshes too (``support_blend`` off: the
        paper's arithmetic, the baseline's numbers at any resolution).
        """
        return cls.paper().with_(localize=True)

    @classmethod
    def paper(cls) -> "MethodOptions":
        """The paper's arithmetic alone, unmasked: Sumner transfer, NNLS weights on hard regions,
        slerp, no extras. A reference for tests and benchmarks (every shape moves a little
        everywhere: the ``rest`` region moves more than the zero shape's error allows), not a method ``generate`` or
        ``evaluate`` offers."""
        return cls(method="mapped", style="none", weight_model="auto", soft_rings=0, blend_shrink=False,
                   change_floor=0.0, guard_flips=False, repair_flips=False, rotation_blend="slerp",
                   contacts=False, localize=False, confidence_fallback=False, support_blend=False)


#: ``generate --method NAME`` -> options.
GENERATE_PRESETS = {"mapped": MethodOptions.default(), "transfer": MethodOptions.transfer()}

#: ``evaluate --variants NAME`` -> options. ``mapped`` is what ``generate``
#: writes; ``transfer`` the baseline; ``published`` the paper's blend alone, with the
#: locality rule every method has (``locality.py``: a shape moves where its source
#: moves and where the target's training shapes do not keep it still; the unmasked
#: ``MethodOptions.paper()`` is no variant: its ``rest`` region moves more than the zero shape's error allows);
#: ``mapped-nocontacts`` / ``transfer-contacts`` switch the contacts off / on;
#: ``mapped-offset-scores`` / ``mapped-region-scores`` score the blend's cross-validation on the
#: solved offsets / on the gradients per hard region.
VARIANTS = {
    "transfer": MethodOptions.transfer(),
    "mapped": MethodOptions.default(),
    "mapped-nocontacts": MethodOptions(contacts=False),
    "mapped-offset-scores": MethodOptions(blend_scores="offsets"),
    "mapped-region-scores": MethodOptions(blend_scores="gradients"),
    "transfer-contacts": MethodOptions(method="transfer"),
    "published": MethodOptions.published(),
    "published-log-soft2": MethodOptions(style="none", weight_model="auto", blend_shrink=False,
                                         soft_rings=2, rotation_blend="log"),
    "mapped-logw": MethodOptions(weight_model="log"),
    "mapped-source": MethodOptions(weight_model="source"),
    "mapped-soft2": MethodOptions(soft_rings=2, rotation_blend="log"),
    "styled-gain": MethodOptions(method="styled", style="gain"),
    "styled-linear": MethodOptions(method="styled", style="linear"),
    "styled-affine": MethodOptions(method="styled", style="affine"),
    "styled-onesided": MethodOptions(method="styled", style="onesided"),
    "styled-auto": MethodOptions(method="styled", style="auto"),
    "gain+mapped": MethodOptions(style="gain"),
    "gain+published": MethodOptions(style="gain", weight_model="auto", blend_shrink=False),
    "affine+mapped": MethodOptions(style="affine"),
}
DEFAULT_VARIANTS = ("transfer", "mapped")
