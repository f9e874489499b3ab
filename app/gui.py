"""The control panel: built once into a :class:`GuiHandles` dataclass.

Every element is created on the server-wide GUI, so every browser tab shows and edits the same
controls: moving a slider in one tab moves it in the others.  This module only lays the panel
out; :mod:`cabbage.app.main` connects the handles to the controller.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import cabbage.scenes
import numpy as np
from cabbage.app.view import COLOURINGS

from cabbage.mesh.shapes import SHAPES
from cabbage.params import METHODS, PRESETS, SOURCE_MODES, Params, unused_fields


@dataclasses.dataclass(frozen=True)
class SliderSpec:
    """A parameter slider: the :class:`Params` field, its label, range, step and hint."""

    field: str
    label: str
    low: float
    high: float
    step: float
    hint: str


def _hint(name: str, extra: str = "") -> str:
    spec = Params.field_specs()[name]
    unit = f" [{spec.unit}]" if spec.unit else ""
    return f"{spec.doc}{unit}.{(' ' + extra) if extra else ''}"


#: Parameter sliders by panel folder.  The first three carry the paper's names and ranges.
SLIDERS: dict[str, tuple[SliderSpec, ...]] = {
    "Growth": (
        SliderSpec("steepness", "steepness", 0.0, 0.95, 0.01,
                   _hint("steepness", "Paper range s in [0, 1).")),
        SliderSpec("cutoff", "cutoff", 0.01, 0.99, 0.01,
                   _hint("cutoff", "Paper range p in (0, 1).")),
    ),
    "Forces": (
        SliderSpec("bending_stiffness", "bending stiffness", 0.005, 0.03, 0.0005,
                   _hint("bending_stiffness", "Paper range 5e-3 to 3e-2.")),
        SliderSpec("stretch_stiffness", "stretch stiffness", 0.5, 4.0, 0.1,
                   _hint("stretch_stiffness")),
        SliderSpec("growth_collision_stiffness", "repulsion stiffness", 0.5, 4.0, 0.1,
                   _hint("growth_collision_stiffness")),
        SliderSpec("growth_collision_threshold", "repulsion threshold", 0.0, 0.5, 0.01,
                   _hint("growth_collision_threshold", "The paper's lowest is 0.1.")),
        SliderSpec("collision_stiffness", "collision stiffness", 0.1, 1.0, 0.05,
                   _hint("collision_stiffness", "Paper range 0.1 to 1.")),
        SliderSpec("gravity", "gravity", 0.0, 0.5, 0.01, _hint("gravity")),
        SliderSpec("torque", "torque", 0.0, 0.5, 0.01, _hint("torque")),
    ),
    "Integration": (
        SliderSpec("dt", "time step", 0.002, 0.02, 0.001, _hint("dt")),
        SliderSpec("k_split", "split factor", 1.0, 2.0, 0.05, _hint("k_split")),
        SliderSpec("alpha", "ODT smoothing", 0.25, 1.0, 0.05, _hint("alpha")),
        SliderSpec("boundary_smoothing", "boundary smoothing", 0.0, 0.2, 0.01,
                   _hint("boundary_smoothing")),
    ),
}

#: Choices of the "quality" dropdown: the engine's defaults or one of its presets.
QUALITY_MODES: tuple[str, ...] = ("standard", *PRESETS)

#: Hint of the "quality" dropdown.
QUALITY_HINT = (
    "standard: the paper's settings. preview: geodesics refreshed rarely, faster, the same "
    "growth. final: strict mode, a second and independent crossing check of every step, "
    "slower. The crossing guard keeps every state free of crossings in all three."
)


#: Hint of the "method" dropdown.
METHOD_HINT = (
    "shell: Cabbage-Shell, stretch and bending forces shape the sheet. collision: "
    "Cabbage-Collision, vertices that grow push their neighbours within one edge length away, "
    "which buckles the sheet sooner. Only the chosen method's sliders are shown."
)


def method_slider_visibility(method: str) -> dict[str, bool]:
    """Which parameter sliders the panel shows for growth ``method`` (field -> shown)."""
    unused = set(unused_fields(method))
    return {s.field: s.field not in unused for specs in SLIDERS.values() for s in specs}


def quality_changes(mode: str) -> dict[str, Any]:
    """The parameter changes that select quality ``mode`` (``standard`` restores defaults)."""
    if mode not in QUALITY_MODES:
        raise ValueError(f"unknown quality {mode!r}; allowed: {', '.join(QUALITY_MODES)}")
    if mode == "standard":
        defaults = Params()
        keys = sorted({k for changes in PRESETS.values() for k in changes})
        return {k: getattr(defaults, k) for k in keys}
    return dict(PRESETS[mode])


def quality_of(params: Params) -> str | None:
    """The quality mode ``params`` are in, or None when they match none of them."""
    for mode in QUALITY_MODES:
        if all(getattr(params, k) == v for k, v in quality_changes(mode).items()):
            return mode
    return None


#: Labels of the download buttons (one button group).
DOWNLOADS: tuple[str, ...] = ("PLY", "OBJ", "GLB", "TOML", "PNG", "3DM")

#: Where the shipped scenes live: the package ``cabbage.scenes`` (the repository's
#: ``assets/scenes``, installed under Cabbage's name).
SCENE_DIR = Path(cabbage.scenes.__file__).resolve().parent

#: The scene dropdown's entry that loads nothing.
NO_SCENE = "(choose a scene)"


def scene_library(folder: Path = SCENE_DIR) -> dict[str, Path]:
    """The shipped scenes by name (file stem), sorted; empty when the folder is missing."""
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def slider_label_of(field: str) -> str:
    """The panel label of a parameter (its slider's label, else the field name spelled out)."""
    for specs in SLIDERS.values():
        for spec in specs:
            if spec.field == field:
                return spec.label
    return field.replace("_", " ")


@dataclasses.dataclass
class GuiHandles:
    """Every control of the panel."""

    rates: Any  # markdown: steps/s and the quality numbers (each tab has its own status line)
    message: Any  # markdown: the last warning or error, or the last info
    play: Any  # button, "Play" / "Pause"
    step: Any  # button
    reset: Any  # button
    undo: Any  # button, "Undo ..." naming the change it reverts
    history: Any  # slider over the kept steps of the lineage on show
    branch: Any  # dropdown of the history's branches
    history_info: Any  # markdown: kept states, spacing, memory, what the shown state was grown with
    history_mb: Any  # number, the memory budget in MB
    scene: Any  # dropdown of the shipped scenes
    scene_upload: Any  # upload button for a scene TOML
    steps_per_frame: Any  # slider
    max_vertices: Any  # number
    quality: Any  # dropdown standard / preview / final
    shape: Any  # dropdown
    seed: Any  # number, -1 = canonical shape
    upload: Any  # upload button
    sources: Any  # dropdown boundary / picked / both
    method: Any  # dropdown shell / collision
    clear_picks: Any  # button
    box_pick: Any  # button: the next box dragged on the canvas picks
    box_unpick: Any  # button: the next box dragged on the canvas unpicks
    brush: Any  # slider, click brush radius in mean edge lengths
    params: dict[str, Any]  # Params field -> slider
    colouring: Any  # dropdown
    show_boundary: Any  # checkbox
    show_picked: Any  # checkbox
    legend: Any  # html colour bar
    follow: Any  # checkbox: zoom out as the mesh grows
    view_fps: Any  # slider: most frames per second sent to each tab
    frame_camera: Any  # button
    plot_vertices: Any  # uplot
    plot_quality: Any  # uplot
    downloads: Any  # button group
    cad_thickness: Any  # number: Params.shell_thickness, 0 = off
    record: Any  # checkbox
    download_recording: Any  # button


def _slider_for(gui, spec: SliderSpec, value: float):
    low, high = min(spec.low, value), max(spec.high, value)
    return gui.add_slider(
        spec.label, min=low, max=high, step=spec.step, initial_value=float(value), hint=spec.hint
    )


def empty_plot_data(series: int) -> tuple[np.ndarray, ...]:
    """uPlot data with one (x, y...) point so the plot renders before the first step."""
    return tuple(np.zeros(1) for _ in range(series + 1))


def build_gui(server, params: Params, *, steps_per_frame: int, max_vertices: int,
              shape: str, seed: int | None, sources: str,
              history_mb: float = 1000.0) -> GuiHandles:
    """Lay out the panel on ``server.gui`` with the given initial values.

    Parameters
    ----------
    server : viser.ViserServer
    params : Params
        Initial slider values.
    steps_per_frame, max_vertices : int
    shape : str
        Initial shape (one of SHAPES).
    seed : int or None
    sources : str
        Initial growth-source mode.
    history_mb : float
        Memory budget of the history, MB.

    Returns
    -------
    GuiHandles
    """
    gui = server.gui
    server.gui.configure_theme(control_width="medium", show_share_button=False)
    rates = gui.add_markdown("")
    message = gui.add_markdown("")
    with gui.add_folder("Run"):
        play = gui.add_button("Pause", icon="player-pause", hint="Play or pause the growth")
        step = gui.add_button("Step", icon="player-track-next", disabled=True,
                              hint="Run one step (while paused)")
        reset = gui.add_button("Reset", icon="refresh",
                               hint="Start over from the chosen initial shape")
        undo = gui.add_button("Undo", icon="arrow-back-up", disabled=True,
                              hint="Revert the last change to a setting or to the picks")
        steps_per_frame_h = gui.add_slider(
            "steps per frame", min=1, max=20, step=1, initial_value=steps_per_frame,
            hint="Simulation steps between two updates of the view",
        )
        max_vertices_h = gui.add_number(
            "stop at", initial_value=max_vertices, min=100, max=1_000_000, step=1000,
            hint="Pause when the mesh reaches this many vertices",
        )
        quality_h = gui.add_dropdown("quality", QUALITY_MODES,
                                     initial_value=quality_of(params) or "standard",
                                     hint=QUALITY_HINT)
    with gui.add_folder("History"):
        history = gui.add_slider(
            "history", min=0, max=1, step=1, initial_value=0,
            hint="Show an earlier state of the run (pauses); Play grows on from the state shown",
        )
        branch = gui.add_dropdown(
            "branch", ("#1",), initial_value="#1",
            hint="Growing on from an earlier state starts a branch; the later states stay "
            "in theirs. Pick one to show its newest state",
        )
        history_info = gui.add_markdown("")
        history_mb_h = gui.add_number(
            "memory (MB)", initial_value=history_mb, min=10, max=1_000_000, step=10,
            hint="Memory the kept states may take; beyond it earlier states are thinned out",
        )
    library = scene_library()
    with gui.add_folder("Start"):
        scene = gui.add_dropdown(
            "scene", (NO_SCENE, *library), initial_value=NO_SCENE,
            hint="Start one of the shipped scenes (assets/scenes), with its schedule",
        )
        scene_upload = gui.add_upload_button(
            "Upload scene", icon="file-upload", mime_type=".toml",
            hint="Start a scene file (TOML): shape or inline mesh, parameters, picks, schedule",
        )
        shape_h = gui.add_dropdown("shape", SHAPES, initial_value=shape,
                                   hint="Built-in initial surface used by Reset")
        seed_h = gui.add_number(
            "seed", initial_value=-1 if seed is None else int(seed), min=-1, max=2**31 - 1,
            step=1, hint="-1: the canonical shape; any other number: a reproducible variant",
        )
        upload = gui.add_upload_button(
            "Upload mesh", icon="upload", mime_type=".obj,.ply,.off,.stl,.glb",
            hint="Start from your own triangle mesh (OBJ, PLY, OFF, STL or GLB)",
        )
    with gui.add_folder("Growth"):
        sources_h = gui.add_dropdown(
            "sources", SOURCE_MODES, initial_value=sources,
            hint="Growth sources: the boundary, the vertices you click, or both",
        )
        clear_picks = gui.add_button("Clear picked sources", icon="eraser")
        box_pick = gui.add_button(
            "Box pick", icon="box-multiple",
            hint="Then drag a box on the canvas: every visible vertex in it becomes a picked "
            "source (Shift-drag removes instead)",
        )
        box_unpick = gui.add_button(
            "Box unpick", icon="box-off",
            hint="Then drag a box on the canvas: the visible picked vertices in it are dropped",
        )
        brush = gui.add_slider(
            "brush radius", min=0.0, max=10.0, step=0.5, initial_value=0.0,
            hint="A click picks (or unpicks) every vertex this many mean edge lengths around "
            "the one hit; 0: just that vertex",
        )
        sliders = {s.field: _slider_for(gui, s, getattr(params, s.field))
                   for s in SLIDERS["Growth"]}
    for folder in ("Forces", "Integration"):
        with gui.add_folder(folder, expand_by_default=folder == "Forces"):
            if folder == "Forces":
                method_h = gui.add_dropdown("method", METHODS, initial_value=params.method,
                                            hint=METHOD_HINT)
            sliders.update({s.field: _slider_for(gui, s, getattr(params, s.field))
                            for s in SLIDERS[folder]})
    with gui.add_folder("View"):
        colouring = gui.add_dropdown("colour by", tuple(COLOURINGS),
                                     initial_value="growth factor")
        legend = gui.add_html("")
        show_boundary = gui.add_checkbox(
            "boundary edges", initial_value=True,
            hint="Orange where the boundary grows (a source), grey where it does not")
        show_picked = gui.add_checkbox("picked sources", initial_value=True,
                                       hint="The vertices you picked, as red dots")
        follow = gui.add_checkbox("follow growth", initial_value=True,
                                  hint="Zoom out as the mesh grows (keeps your view direction)")
        frame_camera = gui.add_button("Frame mesh", icon="focus-2",
                                      hint="Point every tab's camera at the whole mesh")
        view_fps = gui.add_slider(
            "view frames/s", min=1, max=30, step=1, initial_value=30,
            hint="Most frames per second sent to each tab. On a machine without a GPU the "
            "browser's drawing competes with the simulation for the processor: fewer frames "
            "leave it more",
        )
    with gui.add_folder("Plots", expand_by_default=False):
        # the x values are step numbers, not times (uPlot's default x scale is a clock), and
        # the y axis needs room for "30,000"
        steps_x = {"x": {"time": False}}
        plot_vertices = gui.add_uplot(
            empty_plot_data(1),
            ({"label": "step"}, {"label": "vertices", "stroke": "#2a7ab0", "width": 2}),
            title="vertex count", aspect=2.0, scales=steps_x,
            axes=({"label": "step"}, {"label": "vertices", "size": 64}),
        )
        plot_quality = gui.add_uplot(
            empty_plot_data(2),
            ({"label": "step"},
             {"label": "face quality", "stroke": "#2a9d4f", "width": 2},
             {"label": "mean θ² (rad²)", "stroke": "#c0392b", "width": 2}),
            title="quality", aspect=2.0, scales=steps_x,
            axes=({"label": "step"}, {"size": 50}),
        )
    with gui.add_folder("Download"):
        downloads = gui.add_button_group("download", DOWNLOADS)
        cad_thickness = gui.add_number(
            "shell thickness", initial_value=0.0, min=0.0, step=0.001,
            hint="Thickness of the printed shell in the mesh's unit: the growth keeps the sheets "
            "this far apart and the 3DM is this thick; 0: off (3DM 0.1 of the mean edge)",
        )
        record = gui.add_checkbox("record growth", initial_value=False,
                                  hint="Record the scene as it grows, for playback in a browser")
        download_recording = gui.add_button("Download recording", icon="movie", disabled=True)
    for name, shown in method_slider_visibility(params.method).items():
        sliders[name].visible = shown
    return GuiHandles(
        method=method_h, rates=rates, message=message, play=play, step=step, reset=reset, undo=undo,
        history=history, branch=branch, history_info=history_info, history_mb=history_mb_h,
        scene=scene, scene_upload=scene_upload, box_pick=box_pick, box_unpick=box_unpick,
        brush=brush,
        steps_per_frame=steps_per_frame_h, max_vertices=max_vertices_h, quality=quality_h,
        shape=shape_h,
        seed=seed_h, upload=upload, sources=sources_h, clear_picks=clear_picks, params=sliders,
        colouring=colouring, show_boundary=show_boundary, show_picked=show_picked,
        legend=legend, follow=follow, view_fps=view_fps, frame_camera=frame_camera,
        plot_vertices=plot_vertices,
        plot_quality=plot_quality, downloads=downloads, cad_thickness=cad_thickness,
        record=record,
        download_recording=download_recording,
    )
