"""References: where the controller's ``ybar`` (and the background ``y0``) come from.

A reference maps the current frame to the view the camera *should* see at the desired spacing
s̄ (metres) and to the view without the car. ``OracleReference`` renders both exactly (the
paper's Problem 1); ``LearnedReference`` synthesizes them from the frame with the trained
network (Problem 2), every frame, inside the loop's graph. Images are H x W x 3 in [0, 1].
"""

from __future__ import annotations

import abc
import enum
from typing import Self

from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError, as_enum, check_range, check_type
from jaxpix.layers import Autodiff, materialize
from jaxpix.renderer import draw_leader, render_background
from jaxpix.scene import Scene
from jaxpix.synthesizer import SamplerGrid, Synthesizer

Image = Float[Array, "H W 3"]


class BackgroundSource(enum.StrEnum):
    """Where a learned reference takes the generalized error's background ``y0`` from."""

    SYNTH = "synth"  # I_Syn(s0, y): the car pushed far away by the network (the paper's idea)
    RENDER = "render"  # the street rendered without the car (exact, static)


class AbstractReference(abc.ABC):
    """The interface of a reference: ``__call__`` from the frame alone (as a learned
    synthesizer works) and ``observe``, which also renders the frame. Subclasses are pytrees
    (``flax.struct.dataclass``) so that a reference can be vmapped and differentiated."""

    def check(self, camera: Camera) -> Self:
        """Validate concrete settings against ``camera`` (outside jit); returns ``self``."""
        return self

    def with_autodiff(self, autodiff: Autodiff) -> Self:
        """The same reference, built for ``autodiff`` (``Autodiff.FORWARD``: ``jax.jvp``
        through it). A reference without custom derivatives returns itself."""
        as_enum(Autodiff, autodiff, "autodiff mode")
        return self

    @abc.abstractmethod
    def __call__(self, scene: Scene, y: Image, sbar, position) -> tuple[Image, Image]:
        """``(ybar, y0)`` for frame ``y``: s̄ in metres, camera ``position`` in metres."""

    def observe(self, scene: Scene, spacing, sbar, position) -> tuple[Image, Image, Image]:
        """``(y, ybar, y0)``: the frame at ``spacing`` metres and both references."""
        bg = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, bg)
        return (y, *self(scene, y, sbar, position))


@struct.dataclass
class OracleReference(AbstractReference):
    """The exact reference of Problem 1: ``ybar = I_Cam(sbar, Theta, Omega)`` and the
    background ``y0``, both rendered at the camera's current position (one background render
    serves the frame and both references)."""

    def __call__(self, scene: Scene, y, sbar, position):
        y0 = render_background(scene.camera, scene.street, position)
        ybar, _ = draw_leader(scene.camera, scene.leader, sbar, y0)
        return ybar, y0

    def observe(self, scene: Scene, spacing, sbar, position):
        y0 = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, y0)
        ybar, _ = draw_leader(scene.camera, scene.leader, sbar, y0)
        return y, ybar, y0


@struct.dataclass
class LearnedReference(AbstractReference):
    """The reference of Problem 2: ``ybar = I_Syn(sbar, y)`` synthesized from the current
    frame by the trained network. The background ``y0`` is ``BackgroundSource.SYNTH``,
    ``I_Syn(s0, y)`` with a large ``s0`` (metres), or ``BackgroundSource.RENDER``."""

    synth: Synthesizer
    s0: float | Float[Array, ""] = 40.0
    background: BackgroundSource = struct.field(pytree_node=False, default=BackgroundSource.SYNTH)

    def __post_init__(self):
        src = as_enum(BackgroundSource, self.background, "background source")
        object.__setattr__(self, "background", src)

    def check(self, camera: Camera) -> LearnedReference:
        if not isinstance(self.synth, Synthesizer):
            raise JaxpixError(
                f"LearnedReference takes a Synthesizer, got {type(self.synth).__name__}; load "
                "one with jaxpix.load_synthesizer(DIR), or make_reference('learned', DIR)"
            )
        check_range("s0", self.s0, 0.0, lo_open=True, fix="give the background spacing in metres")
        self.synth.check(camera)
        return self

    def with_autodiff(self, autodiff: Autodiff) -> LearnedReference:
        return self.replace(synth=self.synth.with_autodiff(autodiff))

    def _y0(self, y, rendered):
        return rendered() if self.background is BackgroundSource.RENDER else self.synth(y, self.s0)

    def __call__(self, scene: Scene, y, sbar, position):
        bg = lambda: render_background(scene.camera, scene.street, position)  # noqa: E731
        return self.synth(y, sbar), self._y0(y, bg)

    def observe(self, scene: Scene, spacing, sbar, position):
        bg = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, bg)
        # one frame for the network and the controller: left to XLA, each would recompute
        # it in its own fusion, and the two copies could differ in the last bit
        y = materialize(y)
        return y, self.synth(y, sbar), self._y0(y, lambda: bg)


@struct.dataclass
class WarpReference(AbstractReference):
    """A diagnostic reference: appearance flow's own construction with everything else exact.
    ``ybar`` is the exact reference, except on the reference car's pixels, which are the
    frame resampled by the rescaling warp (``quality.rescaling_flow``: the frame's car scaled
    by s / s̄ about the image centre, the sampled points drawn toward the car's centre by
    ``snap`` in [0, 1], 1 being the geometric warp, 0 the whole car from the frame's car
    centre); ``y0`` is the exact background.

    It reads the true spacing, so it is not a reference from pixels alone (``__call__``
    refuses): it is what a synthesizer that warps the frame's car as well as geometry allows
    would give at this resolution, a ceiling of the construction, not a bound on a network
    (a network may blend where a warp can only resample)."""

    snap: float | Float[Array, ""] = 1.0
    grid: SamplerGrid = struct.field(pytree_node=False, default=SamplerGrid.PIXEL_CENTRES)
    autodiff: Autodiff = struct.field(pytree_node=False, default=Autodiff.REVERSE)

    def __post_init__(self):
        object.__setattr__(self, "grid", as_enum(SamplerGrid, self.grid, "sampler grid"))
        object.__setattr__(self, "autodiff", as_enum(Autodiff, self.autodiff, "autodiff mode"))

    def with_autodiff(self, autodiff: Autodiff) -> WarpReference:
        return self.replace(autodiff=as_enum(Autodiff, autodiff, "autodiff mode"))

    def check(self, camera: Camera) -> WarpReference:
        check_range("snap", self.snap, 0.0, 1.0, fix="1 is the geometric warp, 0 the car's centre")
        return self

    def __call__(self, scene: Scene, y, sbar, position):
        raise JaxpixError(
            "WarpReference needs the true spacing, which a frame alone does not give; use its "
            "observe(scene, spacing, sbar, position), as jaxpix.simulate does"
        )

    def observe(self, scene: Scene, spacing, sbar, position):
        from jaxpix.quality import warp_car  # quality -> control -> this module

        bg = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, bg)
        ybar, sil_bar = draw_leader(scene.camera, scene.leader, sbar, bg)
        y = materialize(y)  # read by every sample of the warp: computed once
        return y, warp_car(y, ybar, sil_bar, spacing, sbar, self.grid, self.snap, self.autodiff), bg


def check_reference_type(reference) -> None:
    """A one-line error unless ``reference`` is an ``AbstractReference``."""
    what = "an AbstractReference (OracleReference(), LearnedReference(synth))"
    check_type("reference", reference, AbstractReference, what)


class ReferenceKind(enum.StrEnum):
    """The references by name, as the command line and the workflows' settings give them."""

    ORACLE = "oracle"
    LEARNED = "learned"


def check_reference_options(kind: ReferenceKind | str, checkpoint=None) -> ReferenceKind:
    """``kind`` as a ``ReferenceKind``; a ``checkpoint`` is refused with the oracle, which
    reads none (a checkpoint given there would pass unread, however wrong)."""
    kind = as_enum(ReferenceKind, kind, "reference")
    if kind is ReferenceKind.ORACLE and checkpoint is not None:
        raise JaxpixError(
            f"checkpoint {str(checkpoint)!r} is read only by the learned reference; ask for "
            "reference 'learned' (--reference learned) or drop the checkpoint"
        )
    return kind


def make_reference(kind: ReferenceKind | str, checkpoint=None) -> AbstractReference:
    """The reference named ``kind``; ``checkpoint``: the learned one's synthesizer directory
    (default: the shipped one; refused with the oracle)."""
    if check_reference_options(kind, checkpoint) is ReferenceKind.ORACLE:
        return OracleReference()
    from jaxpix.pretrained import load_synthesizer

    return LearnedReference(load_synthesizer(checkpoint))
