"""The ``darnn-bench`` command line."""
from __future__ import annotations

from pathlib import Path

import typer

from scenegen import gl
from scenegen.cliutil import check_choice, check_positive, fail, run_app

PROG = "darnn-bench"
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Benchmarks and the DA-RNN paper's experiments.")


def _run_and_report(job, report, written: Path) -> None:
    """Run a benchmark and print its report; an unusable --out is a one-line error (like any UserError)."""
    try:
        result = job()
    except OSError as e:
        fail(PROG, f"--out {written.parent}: {e.strerror or e}")
    typer.echo(report(result))
    typer.echo(f"written {written}")


@app.callback()
def _root() -> None:
    """Benchmarks and the DA-RNN paper's experiments."""


@app.command("scenegen-speed")
def scenegen_speed(
    scenes: int = typer.Option(10, help="Scenes to render on each side."),
    frames: int = typer.Option(100, help="Frames per scene."),
    width: int = typer.Option(640),
    height: int = typer.Option(480),
    workers: int = typer.Option(0, help="Render processes (0 = one per core)."),
    gl_platform: str = typer.Option("auto", "--gl", help="egl, osmesa or auto."),
    out: Path = typer.Option(Path("results/bench"), help="Folder for scenegen_speed.json."),
    progress: bool = typer.Option(True),
) -> None:
    """`scenegen render` frames/s against a bare pyrender loop over the same scenes, in one run."""
    from .scenegen_speed import SpeedConfig, report, run

    check_positive(PROG, {"--scenes": scenes, "--frames": frames, "--width": width, "--height": height})
    check_choice(PROG, "--gl", gl_platform, gl.CHOICES)
    _run_and_report(lambda: run(SpeedConfig(scenes, frames, width, height, workers, gl_platform), out, progress),
                    report, out / "scenegen_speed.json")


@app.command("scenegen-memory")
def scenegen_memory(
    frames: int = typer.Option(3000, help="Frames of one scene."),
    scenes: int = typer.Option(300, help="Scenes, each rendered for --frames-per-scene frames."),
    frames_per_scene: int = typer.Option(5),
    width: int = typer.Option(160),
    height: int = typer.Option(120),
    gl_platform: str = typer.Option("auto", "--gl", help="egl, osmesa or auto."),
    out: Path = typer.Option(Path("results/bench"), help="Folder for scenegen_memory.json."),
) -> None:
    """A render worker's resident memory over many frames and over many scenes."""
    from .scenegen_memory import MemoryConfig, report, run

    check_positive(PROG, {"--frames": frames, "--scenes": scenes, "--frames-per-scene": frames_per_scene,
                          "--width": width, "--height": height})
    check_choice(PROG, "--gl", gl_platform, gl.CHOICES)
    _run_and_report(lambda: run(MemoryConfig(frames, scenes, frames_per_scene, width, height, gl=gl_platform), out),
                    report, out / "scenegen_memory.json")


main = run_app(app, PROG)
