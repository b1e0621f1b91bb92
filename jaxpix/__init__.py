"""jaxpix: feedback control from pixels, as one differentiable JAX graph."""

from jaxpix.camera import Camera
from jaxpix.closedloop import SimConfig, Trajectory, simulate
from jaxpix.control import (
    PAPER_GAIN,
    LearnedReference,
    LinearFeedback,
    OracleReference,
    PixelController,
    Scene,
)
from jaxpix.dynamics import CarFollowing, InitialState, LeaderProfile, Plant, plant
from jaxpix.errors import JaxpixError
from jaxpix.pretrained import (
    DEFAULT_CHECKPOINT,
    checkpoint_info,
    export_synthesizer,
    load_synthesizer,
)
from jaxpix.renderer import (
    composite,
    draw_leader,
    leader_coverage,
    quad_coverage,
    render,
    render_background,
    render_layers,
)
from jaxpix.scene import (
    HELDOUT_STREETS,
    LEADER_COLOURS,
    LEADER_LAYERS,
    LEADER_PARTS,
    N_BLOCKS,
    STREETS,
    TRAIN_COLOURS,
    TRAIN_STREETS,
    Leader,
    Quads,
    Street,
    get_leader,
    get_street,
    leader_quads,
    make_street,
    stack,
)
from jaxpix.stability import Summary, initial_grid, summarize, sweep
from jaxpix.synthesizer import SynthConfig, Synthesizer

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "CarFollowing",
    "InitialState",
    "LeaderProfile",
    "Plant",
    "plant",
    "LearnedReference",
    "LinearFeedback",
    "OracleReference",
    "PAPER_GAIN",
    "PixelController",
    "Scene",
    "SimConfig",
    "Summary",
    "SynthConfig",
    "Synthesizer",
    "DEFAULT_CHECKPOINT",
    "checkpoint_info",
    "export_synthesizer",
    "load_synthesizer",
    "Trajectory",
    "initial_grid",
    "simulate",
    "summarize",
    "sweep",
    "HELDOUT_STREETS",
    "JaxpixError",
    "LEADER_COLOURS",
    "LEADER_LAYERS",
    "LEADER_PARTS",
    "Leader",
    "N_BLOCKS",
    "Quads",
    "STREETS",
    "Street",
    "TRAIN_COLOURS",
    "TRAIN_STREETS",
    "composite",
    "draw_leader",
    "get_leader",
    "get_street",
    "leader_coverage",
    "leader_quads",
    "make_street",
    "quad_coverage",
    "render",
    "render_background",
    "render_layers",
    "stack",
]
