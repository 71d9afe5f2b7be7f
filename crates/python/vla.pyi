"""π0, π0.5 and GR00T N1.5 inference with AutoHorizon, natively in Rust.

Numpy in, numpy out; the GIL is released while a chunk is computed; the engine's refusals
are ``VlaError`` with the one-line message ``vla`` prints. See docs/python.md.
"""

import os
from typing import Literal, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

class VlaError(ValueError):
    """What the engine refused or could not do, with its one-line message."""

class Spec:
    """What a loaded policy takes and gives."""

    family: str
    """"π0.5", "π0" or "GR00T N1.5"."""
    cameras: list[str]
    """The checkpoint's camera feature names, in slot order (empty for raw=True)."""
    state_dim: int | None
    """The state length the checkpoint requires, where its stats fix it."""
    max_state_dim: int | None
    """The longest state it takes, where only a bound is known."""
    action_dim: int
    """The robot's action width (raw=True: the model's)."""
    action_width: int
    """The width of the model's action rows (the noise's last axis)."""
    chunk_size: int
    """Actions per chunk (the prediction horizon p)."""
    image_size: int
    """The side of the square frames the vision tower takes."""
    every_camera_required: bool
    """GR00T needs a frame from every camera; π0 / π0.5 mask a camera not given."""
    raw: bool
    """Loaded with raw=True: only infer_raw runs."""

class Chunk:
    """One predicted chunk and its execution horizon."""

    actions: npt.NDArray[np.float32]
    """(chunk, action_dim) in the robot's units (infer_raw: the model's space)."""
    horizon: int
    """How many of the first actions to execute, 1 ≤ horizon ≤ chunk."""
    strategy: str
    forward: int | None
    """AutoHorizon's forward estimate (None for the other strategies)."""
    backward: int | None
    attention: npt.NDArray[np.float32] | None
    """(steps, layers, heads, chunk, keys) at captured_steps, when capture= asked for it."""
    captured_steps: list[int] | None
    warnings: list[str]
    @property
    def timings(self) -> dict[str, float]:
        """Milliseconds: load, infer (or prefix and denoise), horizon."""
    @property
    def executed(self) -> npt.NDArray[np.float32]:
        """actions[:horizon]."""

class Horizon:
    """AutoHorizon's estimate."""

    horizon: int
    forward: int
    backward: int
    chunk_size: int

Capture = bool | Literal["all", "none"] | str | Sequence[int] | None

class Policy:
    """A checkpoint (π0.5, π0 or GR00T N1.5; its config.json says which), loaded once.

    Calls may come from any thread; they run one at a time, without the GIL.
    """

    @staticmethod
    def load(
        path_or_hub_id: str | os.PathLike[str],
        precision: Literal["f32", "bf16", "auto"] = "auto",
        strategy: str = "autohorizon",
        tokenizer: str | os.PathLike[str] | None = None,
        asset_id: str | None = None,
        prompt_format: Literal["pi05", "pi05-padded-state", "task-only"] | None = None,
        raw: bool = False,
        eagle_config: str | os.PathLike[str] | None = None,
    ) -> Policy:
        """Loads a checkpoint directory or hub id (owner/name) as `vla infer` does.

        strategy: autohorizon[:Q:TAU[:STEP]] | static:E | random[:SEED] | action-trigger:T |
        uncertainty:T[:K]. raw=True loads the network alone (no tokenizer or stats), for
        infer_raw only; eagle_config is GR00T's Eagle 2.5 config.json for it.
        """
    @property
    def spec(self) -> Spec: ...
    @property
    def strategy(self) -> str: ...
    def infer(
        self,
        images: dict[str, npt.NDArray[np.uint8] | npt.NDArray[np.floating]],
        prompt: str,
        state: npt.ArrayLike | None = None,
        seed: int | None = None,
        rtc: dict[str, object] | None = None,
        capture: Capture = None,
        noise: npt.ArrayLike | None = None,
    ) -> Chunk:
        """One chunk from frames, the instruction and the raw state (= `vla infer --json`).

        images: {camera: frame}, names with or without ``observation.images.``; a frame is
        uint8 (H, W, 3) or float (3, H, W) in [0, 1]. seed: this chunk's noise seed (later
        chunks without one take the next seeds). rtc: dict(prefix=(rows, action_dim) robot
        units, delay=int[, horizon=int, schedule="zeros"|"ones"|"linear"|"exp",
        max_guidance=float]). capture: True (the strategy's step, else step 2), "all", "0,2,9"
        or a list of steps; the attention comes back in Chunk.attention.
        """
    def infer_raw(
        self,
        inputs: dict[str, npt.ArrayLike] | str | os.PathLike[str],
        seed: int | None = None,
        rtc: dict[str, object] | None = None,
        capture: Capture = None,
        noise: npt.ArrayLike | None = None,
    ) -> Chunk:
        """One chunk from the model's raw inputs (= `vla infer --inputs FILE --json`)."""

def horizon(
    attention: npt.ArrayLike | Chunk,
    strategy: str = "autohorizon",
    step: int | None = None,
    captured_steps: Sequence[int] | None = None,
) -> Horizon:
    """AutoHorizon's execution horizon from attention alone (= `vla horizon --json`)."""
