"""The control panel: built once into a :class:`GuiHandles` dataclass.

Every element is created on the server-wide GUI, so every browser tab shows and edits the same
controls: moving a slider in one tab moves it in the others.  This module only lays the panel
out; :mod:`cabbage.app.main` connects the handles to the controller.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from cabbage.app.view import COLOURINGS

from cabbage.mesh.shapes import SHAPES
from cabbage.params import PRESETS, SOURCE_MODES, Params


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
    "standard: the paper's settings. preview: geodesics refreshed rarely, no crossing checks, "
    "about 1.5x faster. final: strict mode, never accepts a state whose faces cross, about 2x "
    "slower."
)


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


@dataclasses.dataclass
class GuiHandles:
    """Every control of the panel."""

    status: Any  # markdown: "step 120 · 2,431 vertices · 48 sources · 1 picked"
    rates: Any  # markdown: steps/s, frames/s, message size, quality numbers
    message: Any  # markdown: the last warning or error, or the last info
    play: Any  # button, "Play" / "Pause"
    step: Any  # button
    reset: Any  # button
    steps_per_frame: Any  # slider
    max_vertices: Any  # number
    quality: Any  # dropdown standard / preview / final
    shape: Any  # dropdown
    seed: Any  # number, -1 = canonical shape
    upload: Any  # upload button
    sources: Any  # dropdown boundary / picked / both
    clear_picks: Any  # button
    params: dict[str, Any]  # Params field -> slider
    colouring: Any  # dropdown
    show_boundary: Any  # checkbox
    show_sources: Any  # checkbox
    legend: Any  # html colour bar
    follow: Any  # checkbox: zoom out as the mesh grows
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
              shape: str, seed: int | None, sources: str) -> GuiHandles:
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

    Returns
    -------
    GuiHandles
    """
    gui = server.gui
    server.gui.configure_theme(control_width="medium", show_share_button=False)
    status = gui.add_markdown("step 0 · 0 vertices · 0 sources · 0 picked")
    rates = gui.add_markdown("")
    message = gui.add_markdown("")
    with gui.add_folder("Run"):
        play = gui.add_button("Pause", icon="player-pause", hint="Play or pause the growth")
        step = gui.add_button("Step", icon="player-track-next", disabled=True,
                              hint="Run one step (while paused)")
        reset = gui.add_button("Reset", icon="refresh",
                               hint="Start over from the chosen initial shape")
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
    with gui.add_folder("Initial shape"):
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
        sliders = {s.field: _slider_for(gui, s, getattr(params, s.field))
                   for s in SLIDERS["Growth"]}
    for folder in ("Forces", "Integration"):
        with gui.add_folder(folder, expand_by_default=folder == "Forces"):
            sliders.update({s.field: _slider_for(gui, s, getattr(params, s.field))
                            for s in SLIDERS[folder]})
    with gui.add_folder("View"):
        colouring = gui.add_dropdown("colour by", tuple(COLOURINGS),
                                     initial_value="growth factor")
        legend = gui.add_html("")
        show_boundary = gui.add_checkbox("boundary edges", initial_value=True)
        show_sources = gui.add_checkbox("growth sources", initial_value=True)
        follow = gui.add_checkbox("follow growth", initial_value=True,
                                  hint="Zoom out as the mesh grows (keeps your view direction)")
        frame_camera = gui.add_button("Frame mesh", icon="focus-2",
                                      hint="Point every tab's camera at the whole mesh")
    with gui.add_folder("Plots", expand_by_default=False):
        plot_vertices = gui.add_uplot(
            empty_plot_data(1),
            ({"label": "step"}, {"label": "vertices", "stroke": "#2a7ab0", "width": 2}),
            title="vertex count", aspect=2.0,
        )
        plot_quality = gui.add_uplot(
            empty_plot_data(2),
            ({"label": "step"},
             {"label": "face quality", "stroke": "#2a9d4f", "width": 2},
             {"label": "mean θ² (rad²)", "stroke": "#c0392b", "width": 2}),
            title="quality", aspect=2.0,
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
    return GuiHandles(
        status=status, rates=rates, message=message, play=play, step=step, reset=reset,
        steps_per_frame=steps_per_frame_h, max_vertices=max_vertices_h, quality=quality_h,
        shape=shape_h,
        seed=seed_h, upload=upload, sources=sources_h, clear_picks=clear_picks, params=sliders,
        colouring=colouring, show_boundary=show_boundary, show_sources=show_sources,
        legend=legend, follow=follow, frame_camera=frame_camera, plot_vertices=plot_vertices,
        plot_quality=plot_quality, downloads=downloads, cad_thickness=cad_thickness,
        record=record,
        download_recording=download_recording,
    )
