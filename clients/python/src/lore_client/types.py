"""Answers of the service as dataclasses, built from its JSON.

Each answer keeps the whole decoded JSON in ``raw``, so fields a newer server adds stay reachable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from .images import ImageLike

Json = Dict[str, Any]


def _opt_str(value: Any) -> Optional[str]:
    return None if value is None else str(value)


def _opt_float(value: Any) -> Optional[float]:
    return None if value is None else float(value)


def _opt_int(value: Any) -> Optional[int]:
    return None if value is None else int(value)


@dataclass(frozen=True)
class Viewpoint:
    """A camera direction around the object in degrees; elevation 90 looks straight down, 0 is level."""

    azimuth_deg: float
    elevation_deg: float

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Viewpoint:
        return cls(float(data["azimuth_deg"]), float(data["elevation_deg"]))

    @classmethod
    def from_optional(cls, data: Any) -> Optional[Viewpoint]:
        return None if data is None else cls.from_json(data)

    def to_json(self) -> Json:
        return {"azimuth_deg": self.azimuth_deg, "elevation_deg": self.elevation_deg}

    def angle_to(self, other: Viewpoint) -> float:
        """Great-circle angle to ``other`` in degrees (0..180)."""
        a1, e1 = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        a2, e2 = math.radians(other.azimuth_deg), math.radians(other.elevation_deg)
        h = math.sin((e2 - e1) / 2) ** 2 + math.cos(e1) * math.cos(e2) * math.sin((a2 - a1) / 2) ** 2
        return math.degrees(2 * math.asin(min(1.0, math.sqrt(h))))


@dataclass(frozen=True)
class View:
    """One view of an object for learning, teaching or observing: the crop and, optionally, where from."""

    rgb: ImageLike
    depth: Optional[ImageLike] = None
    mask: Optional[ImageLike] = None
    viewpoint: Optional[Viewpoint] = None


#: Where a view is expected: a :class:`View`, or just its RGB image.
ViewLike = Union[View, ImageLike]


@dataclass(frozen=True)
class Label:
    category: str
    instance: Optional[str] = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Label:
        return cls(str(data["category"]), _opt_str(data.get("instance")))

    def to_json(self) -> Json:
        out: Json = {"category": self.category}
        if self.instance is not None:
            out["instance"] = self.instance
        return out


#: A label: a :class:`Label`, a category alone, or ``(category, instance)``.
LabelLike = Union[Label, str, Tuple[str, Optional[str]]]


def to_label(label: LabelLike) -> Label:
    if isinstance(label, Label):
        return label
    if isinstance(label, str):
        return Label(label)
    category, instance = label
    return Label(category, instance)


@dataclass(frozen=True)
class ScoredClass:
    category: str
    instance: Optional[str]
    confidence: float

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScoredClass:
        return cls(str(data["category"]), _opt_str(data.get("instance")), float(data["confidence"]))


@dataclass(frozen=True)
class Classification:
    """The answer for one crop."""

    category: str
    instance: Optional[str]
    confidence: float
    instance_confidence: float
    unknown: bool
    unknown_score: Optional[float]
    new_instance: bool
    new_instance_score: Optional[float]
    top_k: List[ScoredClass]
    top_k_instances: List[ScoredClass]
    compared_on: str
    unknown_id: Optional[int]
    steps: List[str]
    timings: Dict[str, float]
    #: Probability that the object is of no learned category (``unknown`` is ``p_unknown > 0.5``).
    p_unknown: Optional[float] = None
    #: Probability that the object is none of the learned instances (at least ``p_unknown``).
    p_new_instance: Optional[float] = None
    #: The knowledge generation the answer was computed on.
    generation: Optional[int] = None
    raw: Json = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> Classification:
        return cls(
            category=str(data["category"]),
            instance=_opt_str(data.get("instance")),
            confidence=float(data["confidence"]),
            instance_confidence=float(data["instance_confidence"]),
            unknown=bool(data["unknown"]),
            unknown_score=_opt_float(data.get("unknown_score")),
            new_instance=bool(data["new_instance"]),
            new_instance_score=_opt_float(data.get("new_instance_score")),
            top_k=[ScoredClass.from_json(c) for c in data.get("top_k", [])],
            top_k_instances=[ScoredClass.from_json(c) for c in data.get("top_k_instances", [])],
            compared_on=str(data.get("compared_on", "")),
            unknown_id=_opt_int(data.get("unknown_id")),
            steps=[str(s) for s in data.get("steps", [])],
            timings={str(k): float(v) for k, v in dict(data.get("timings", {})).items()},
            p_unknown=_opt_float(data.get("p_unknown")),
            p_new_instance=_opt_float(data.get("p_new_instance")),
            generation=_opt_int(data.get("generation")),
            raw=data,
        )


@dataclass(frozen=True)
class LearnResult:
    outcome: str
    node_id: int
    nodes: int
    view_id: Optional[int]
    new_class: bool
    #: The knowledge generation this learning made; every later answer has at least it.
    generation: Optional[int] = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LearnResult:
        return cls(
            outcome=str(data["outcome"]),
            node_id=int(data["node_id"]),
            nodes=int(data["nodes"]),
            view_id=_opt_int(data.get("view_id")),
            new_class=bool(data["new_class"]),
            generation=_opt_int(data.get("generation")),
        )


@dataclass(frozen=True)
class Forgotten:
    nodes_removed: int
    views_removed: int

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Forgotten:
        return cls(int(data["nodes_removed"]), int(data["views_removed"]))


@dataclass(frozen=True)
class InstanceInfo:
    instance: str
    nodes: int


@dataclass(frozen=True)
class ClassInfo:
    category: str
    nodes: int
    instances: List[InstanceInfo]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ClassInfo:
        return cls(
            category=str(data["category"]),
            nodes=int(data["nodes"]),
            instances=[InstanceInfo(str(i["instance"]), int(i["nodes"])) for i in data.get("instances", [])],
        )


@dataclass(frozen=True)
class StoredView:
    """A kept view of a class, as ``GET /v1/classes/.../views`` lists it."""

    id: int
    category: str
    instance: Optional[str]
    source: Any
    bytes: int
    created_at: int
    thumbnail: str

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> StoredView:
        return cls(
            id=int(data["id"]),
            category=str(data["category"]),
            instance=_opt_str(data.get("instance")),
            source=data.get("source"),
            bytes=int(data["bytes"]),
            created_at=int(data["created_at"]),
            thumbnail=str(data.get("thumbnail", "")),
        )


@dataclass(frozen=True)
class CurvePoint:
    """One arrival of a teaching session: how the session's learning curve stood after it."""

    captured: int
    selected: int
    arrival_margin: float
    recognised: bool
    streak: int
    accuracy: float
    covered: float

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CurvePoint:
        return cls(
            captured=int(data["captured"]),
            selected=int(data["selected"]),
            arrival_margin=float(data["arrival_margin"]),
            recognised=bool(data["recognised"]),
            streak=int(data["streak"]),
            accuracy=float(data["accuracy"]),
            covered=float(data["covered"]),
        )


@dataclass(frozen=True)
class TeachStatus:
    """A teaching session's state; ``capture_more`` False means the server wants no more views."""

    id: str
    label: Label
    state: str
    captured: int
    selected: int
    capture_more: bool
    stop: Optional[str]
    streak: int
    patience: int
    next_view: Optional[Viewpoint]
    curve: List[CurvePoint]
    opened_by: str
    opened_at: int
    raw: Json = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> TeachStatus:
        return cls(
            id=str(data["id"]),
            label=Label.from_json(data["label"]),
            state=str(data["state"]),
            captured=int(data["captured"]),
            selected=int(data["selected"]),
            capture_more=bool(data["capture_more"]),
            stop=_opt_str(data.get("stop")),
            streak=int(data["streak"]),
            patience=int(data["patience"]),
            next_view=Viewpoint.from_optional(data.get("next_view")),
            curve=[CurvePoint.from_json(p) for p in data.get("curve", [])],
            opened_by=str(data.get("opened_by", "")),
            opened_at=int(data.get("opened_at", 0)),
            raw=data,
        )


@dataclass(frozen=True)
class TeachCommitted:
    """What commit kept: ``stored`` views (``view_ids``) of ``captured``, ``discarded`` the rest."""

    id: str
    label: Label
    captured: int
    stored: int
    discarded: int
    augmented: int
    view_ids: List[int]
    nodes: int
    raw: Json = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> TeachCommitted:
        return cls(
            id=str(data["id"]),
            label=Label.from_json(data["label"]),
            captured=int(data["captured"]),
            stored=int(data["stored"]),
            discarded=int(data["discarded"]),
            augmented=int(data.get("augmented", 0)),
            view_ids=[int(v) for v in data.get("view_ids", [])],
            nodes=int(data["nodes"]),
            raw=data,
        )


@dataclass(frozen=True)
class TeachResult:
    """What :meth:`Client.teach` did: views offered, the last status, and the commit."""

    offered: int
    status: TeachStatus
    committed: TeachCommitted


@dataclass(frozen=True)
class Belief:
    """The fused belief of an observation session."""

    views: int
    categories: List[Tuple[str, float]]
    category: str
    instance: Optional[str]
    instance_confidence: float
    confidence: float
    entropy: float
    margin: float
    unknown: bool
    new_instance: bool
    #: The views' ``p_unknown`` pooled as their mean log-odds (``unknown`` is ``p_unknown > 0.5``).
    p_unknown: Optional[float]
    #: The views' ``p_new_instance`` pooled the same way (``new_instance`` is ``p_new_instance > 0.5``).
    p_new_instance: Optional[float]
    done: bool
    stop_reason: Optional[str]
    next_view: Optional[Viewpoint]
    raw: Json = field(repr=False, compare=False)

    @staticmethod
    def _fields(data: Json) -> Dict[str, Any]:
        return {
            "views": int(data["views"]),
            "categories": [(str(c), float(p)) for c, p in data.get("categories", [])],
            "category": str(data["category"]),
            "instance": _opt_str(data.get("instance")),
            "instance_confidence": float(data["instance_confidence"]),
            "confidence": float(data["confidence"]),
            "entropy": float(data["entropy"]),
            "margin": float(data["margin"]),
            "unknown": bool(data["unknown"]),
            "new_instance": bool(data["new_instance"]),
            "p_unknown": _opt_float(data.get("p_unknown")),
            "p_new_instance": _opt_float(data.get("p_new_instance")),
            "done": bool(data["done"]),
            "stop_reason": _opt_str(data.get("stop_reason")),
            "next_view": Viewpoint.from_optional(data.get("next_view")),
            "raw": data,
        }

    @classmethod
    def from_json(cls, data: Json) -> Belief:
        return cls(**cls._fields(data))


@dataclass(frozen=True)
class ObservationStep(Belief):
    """The belief after one more view, with that view's own verdict."""

    id: str = ""
    view_category: str = ""
    view_unknown: bool = False
    view_new_instance: bool = False
    total_ms: float = 0.0

    @classmethod
    def from_json(cls, data: Json) -> ObservationStep:
        return cls(
            **Belief._fields(data),
            id=str(data["id"]),
            view_category=str(data["view_category"]),
            view_unknown=bool(data["view_unknown"]),
            view_new_instance=bool(data["view_new_instance"]),
            total_ms=float(data.get("total_ms", 0.0)),
        )


@dataclass(frozen=True)
class ObservationClosed(Belief):
    """The final belief; ``unknown_id`` names the queued view when the session ended unsure."""

    unknown_id: Optional[int] = None

    @classmethod
    def from_json(cls, data: Json) -> ObservationClosed:
        return cls(**Belief._fields(data), unknown_id=_opt_int(data.get("unknown_id")))


@dataclass(frozen=True)
class ObservationOpened:
    id: str
    policy: Json


@dataclass(frozen=True)
class ObservationResult:
    """What :meth:`Client.observe` did: every step's answer and the close answer."""

    id: str
    steps: List[ObservationStep]
    closed: ObservationClosed
    viewpoints: List[Optional[Viewpoint]]


@dataclass(frozen=True)
class Prediction:
    category: str
    instance: Optional[str]
    confidence: float
    novelty: Optional[float]
    top_k: List[ScoredClass]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Prediction:
        return cls(
            category=str(data["category"]),
            instance=_opt_str(data.get("instance")),
            confidence=float(data["confidence"]),
            novelty=_opt_float(data.get("novelty")),
            top_k=[ScoredClass.from_json(c) for c in data.get("top_k", [])],
        )


@dataclass(frozen=True)
class Unknown:
    """A queued crop waiting for a tutor."""

    id: int
    created_at: int
    last_seen: int
    seen: int
    source: Json
    prediction: Prediction
    model_id: str
    bytes: int
    crop: str
    raw: Json = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> Unknown:
        return cls(
            id=int(data["id"]),
            created_at=int(data["created_at"]),
            last_seen=int(data["last_seen"]),
            seen=int(data["seen"]),
            source=dict(data.get("source", {})),
            prediction=Prediction.from_json(data["prediction"]),
            model_id=str(data.get("model_id", "")),
            bytes=int(data.get("bytes", 0)),
            crop=str(data.get("crop", "")),
            raw=data,
        )


@dataclass(frozen=True)
class UnknownPage:
    unknowns: List[Unknown]
    total: int
    capacity: int
    next_cursor: Optional[int]

    @classmethod
    def from_json(cls, data: Json) -> UnknownPage:
        return cls(
            unknowns=[Unknown.from_json(u) for u in data.get("unknowns", [])],
            total=int(data["total"]),
            capacity=int(data["capacity"]),
            next_cursor=_opt_int(data.get("next_cursor")),
        )


@dataclass(frozen=True)
class LabelledUnknown:
    id: int
    label: Label
    learned: LearnResult

    @classmethod
    def from_json(cls, data: Json) -> LabelledUnknown:
        return cls(int(data["id"]), Label.from_json(data["label"]), LearnResult.from_json(data["learned"]))


@dataclass(frozen=True)
class Stats:
    """``GET /v1/stats``: the main figures as fields, everything (calibration, accuracy, ...) in ``raw``."""

    classes: int
    labels: int
    nodes: int
    edges: int
    stored_views: int
    bytes_on_disk: int
    model_id: str
    inputs_learned: int
    uptime_seconds: float
    unknowns_queued: int
    classifications: int
    corrections: int
    #: Whether the held-out calibration describes the knowledge as it is now (the server refits it with every
    #: batch before acknowledging the batch, so this is false only while a batch is being applied).
    calibration_current: bool
    raw: Json = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> Stats:
        accuracy = dict(data.get("accuracy", {}))
        unknowns = dict(data.get("unknowns", {}))
        held_out = dict(dict(data.get("calibration", {})).get("held_out") or {})
        return cls(
            classes=int(data["classes"]),
            labels=int(data["labels"]),
            nodes=int(data["nodes"]),
            edges=int(data["edges"]),
            stored_views=int(data["stored_views"]),
            bytes_on_disk=int(data["bytes_on_disk"]),
            model_id=str(data["model_id"]),
            inputs_learned=int(data["inputs_learned"]),
            uptime_seconds=float(data["uptime_seconds"]),
            unknowns_queued=int(unknowns.get("queued", 0)),
            classifications=int(accuracy.get("classifications", 0)),
            corrections=int(accuracy.get("corrections", 0)),
            calibration_current=bool(held_out.get("current", True)),
            raw=data,
        )


@dataclass(frozen=True)
class Health:
    status: str
    reason: Optional[str] = None


@dataclass(frozen=True)
class WhoAmI:
    actor: str
    role: str
    authenticated: bool
    may: List[str]


@dataclass(frozen=True)
class Region:
    """A box in frame pixels, top-left origin."""

    x: int
    y: int
    width: int
    height: int

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Region:
        return cls(int(data["x"]), int(data["y"]), int(data["width"]), int(data["height"]))


@dataclass(frozen=True)
class FrameBox:
    """A box to classify in a frame, with an optional id the server echoes back."""

    x: int
    y: int
    width: int
    height: int
    id: Optional[str] = None

    def to_json(self) -> Json:
        out: Json = {"x": self.x, "y": self.y, "width": self.width, "height": self.height}
        if self.id is not None:
            out["id"] = self.id
        return out


#: A box: :class:`FrameBox`, :class:`Region`, ``(x, y, width, height)`` or a dict with those keys.
BoxLike = Union[FrameBox, Region, Tuple[int, int, int, int], Mapping[str, Any]]


def to_box(box: BoxLike) -> Json:
    if isinstance(box, FrameBox):
        return box.to_json()
    if isinstance(box, Region):
        return {"x": box.x, "y": box.y, "width": box.width, "height": box.height}
    if isinstance(box, tuple):
        x, y, w, h = box
        return {"x": int(x), "y": int(y), "width": int(w), "height": int(h)}
    return dict(box)


@dataclass(frozen=True)
class FrameObject:
    """One object of a frame: its box, its label value (when cut from a label image) and its answer."""

    id: Optional[str]
    region: Region
    label: Optional[int]
    answer: Classification

    @classmethod
    def from_json(cls, data: Json) -> FrameObject:
        ident = data.get("id")
        return cls(
            id=None if ident in (None, "") else str(ident),
            region=Region.from_json(data["region"]),
            label=_opt_int(data.get("label")),
            answer=Classification.from_json(data["answer"]),
        )


@dataclass(frozen=True)
class FrameResult:
    frame_id: Optional[str]
    objects: List[FrameObject]
    timings: Dict[str, float]
    raw: Json = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Json) -> FrameResult:
        frame_id = data.get("frame_id")
        return cls(
            frame_id=None if frame_id in (None, "") else str(frame_id),
            objects=[FrameObject.from_json(o) for o in data.get("objects", [])],
            timings={str(k): float(v) for k, v in dict(data.get("timings", {})).items()},
            raw=data,
        )


def eth80_viewpoint(name: str) -> Optional[Viewpoint]:
    """The direction an ETH-80 file name encodes (``<instance>-<polar>-<azimuth>.<ext>``, the polar angle
    measured from the top), or ``None`` when the name has no such suffix."""
    stem = name.rsplit("/", 1)[-1]
    stem = stem.rsplit(".", 1)[0]
    parts = stem.split("-")
    if len(parts) < 3:
        return None
    try:
        polar, azimuth = float(parts[-2]), float(parts[-1])
    except ValueError:
        return None
    return Viewpoint(azimuth, 90.0 - polar)


def nearest(viewpoint: Viewpoint, candidates: Sequence[Viewpoint]) -> int:
    """Index of the candidate nearest to ``viewpoint`` on the sphere."""
    if not candidates:
        raise ValueError("no candidates")
    return min(range(len(candidates)), key=lambda i: viewpoint.angle_to(candidates[i]))
