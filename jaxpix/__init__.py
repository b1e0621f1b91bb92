"""jaxpix: feedback control from pixels, as one differentiable JAX graph.

The public API, in the order of the loop: camera -> scene -> render -> synthesizer ->
reference -> control -> closed loop -> stability sweeps -> gain tuning -> theory.
Workflows built on it: ``jaxpix.train`` (training the synthesizer) and ``jaxpix.analysis``
(sweeps, tuning, reports); the command line is ``jaxpix`` (``jaxpix.cli``).
"""

from importlib import metadata as _metadata

from jaxpix.camera import Camera
from jaxpix.checkpoints import seal_checkpoint, verify_checkpoint
from jaxpix.closedloop import CameraMotion, Mode, SimConfig, Trajectory, observe, simulate
from jaxpix.control import (
    PAPER_GAIN,
    AbstractController,
    ErrorKind,
    LinearFeedback,
    Observation,
    PDController,
    PixelController,
    error_image,
    force_error,
)
from jaxpix.dynamics import CarFollowing, InitialState, LeaderProfile, Plant, plant
from jaxpix.errors import JaxpixError
from jaxpix.gains import (
    AbstractGain,
    GainKind,
    PDGain,
    PixelMapGain,
    ScalarGain,
    SmoothGain,
    initial_gain,
    load_gain,
    save_gain,
)
from jaxpix.layers import Autodiff
from jaxpix.pretrained import (
    DEFAULT_CHECKPOINT,
    average_synthesizers,
    checkpoint_info,
    export_average,
    export_synthesizer,
    load_synthesizer,
)
from jaxpix.reference import (
    AbstractReference,
    BackgroundSource,
    LearnedReference,
    OracleReference,
    ReferenceKind,
    WarpReference,
    make_reference,
)
from jaxpix.renderer import draw_leader, render, render_background
from jaxpix.scene import (
    HELDOUT_STREETS,
    LEADER_COLOURS,
    STREETS,
    TRAIN_COLOURS,
    TRAIN_STREETS,
    Lanes,
    Leader,
    Scene,
    Street,
    StreetStyle,
    get_leader,
    get_street,
    make_street,
    stack,
)
from jaxpix.sof import SOFResult, closed_form, solve_sof
from jaxpix.stability import Summary, initial_grid, summarize, sweep
from jaxpix.synthesizer import FlowNet, SamplerGrid, SynthConfig, Synthesizer
from jaxpix.tuning import (
    CostConfig,
    Episodes,
    TuneOptions,
    TuneResult,
    autodiff_for,
    closed_loop_cost,
    forward_value_and_grad,
    make_episodes,
    tune,
)
from jaxpix.uub import bound_scale, error_envelope, theorem2

try:  # the installed distribution's version, declared once in pyproject.toml
    __version__ = _metadata.version("jaxpix")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    # camera and scene
    "Camera",
    "Scene",
    "Street",
    "Leader",
    "StreetStyle",
    "Lanes",
    "STREETS",
    "TRAIN_STREETS",
    "HELDOUT_STREETS",
    "LEADER_COLOURS",
    "TRAIN_COLOURS",
    "get_street",
    "get_leader",
    "make_street",
    "stack",
    # render
    "render",
    "render_background",
    "draw_leader",
    # synthesizer
    "FlowNet",
    "SynthConfig",
    "SamplerGrid",
    "Synthesizer",
    "Autodiff",
    "DEFAULT_CHECKPOINT",
    "average_synthesizers",
    "checkpoint_info",
    "export_average",
    "export_synthesizer",
    "load_synthesizer",
    # checkpoints (checksummed)
    "seal_checkpoint",
    "verify_checkpoint",
    # reference and control
    "AbstractReference",
    "OracleReference",
    "WarpReference",
    "LearnedReference",
    "BackgroundSource",
    "ReferenceKind",
    "make_reference",
    "AbstractController",
    "Observation",
    "PixelController",
    "PDController",
    "LinearFeedback",
    "ErrorKind",
    "PAPER_GAIN",
    "error_image",
    "force_error",
    # dynamics and the closed loop
    "CarFollowing",
    "InitialState",
    "LeaderProfile",
    "Plant",
    "plant",
    "SimConfig",
    "Mode",
    "CameraMotion",
    "Trajectory",
    "observe",
    "simulate",
    # stability
    "Summary",
    "initial_grid",
    "summarize",
    "sweep",
    # tuning
    "AbstractGain",
    "GainKind",
    "ScalarGain",
    "PixelMapGain",
    "SmoothGain",
    "PDGain",
    "initial_gain",
    "save_gain",
    "load_gain",
    "CostConfig",
    "Episodes",
    "TuneOptions",
    "TuneResult",
    "make_episodes",
    "closed_loop_cost",
    "autodiff_for",
    "forward_value_and_grad",
    "tune",
    # theory
    "SOFResult",
    "closed_form",
    "solve_sof",
    "theorem2",
    "error_envelope",
    "bound_scale",
    "JaxpixError",
]

_MOVED = {  # names the top level no longer exports: rasterizer internals
    "composite": "removed (it had no users)",
    "leader_coverage": "jaxpix.renderer.leader_coverage",
    "quad_coverage": "jaxpix.renderer.quad_coverage",
    "render_layers": "jaxpix.renderer.render_layers",
    "leader_quads": "jaxpix.scene.leader_quads",
    "Quads": "jaxpix.scene.Quads",
    "LEADER_LAYERS": "jaxpix.scene.LEADER_LAYERS",
    "LEADER_PARTS": "jaxpix.scene.LEADER_PARTS",
    "N_BLOCKS": "jaxpix.scene.N_BLOCKS",
}


def __getattr__(name: str):
    if name in _MOVED:
        raise AttributeError(f"jaxpix.{name} is no longer exported: see {_MOVED[name]}")
    raise AttributeError(f"module 'jaxpix' has no attribute {name!r}")
