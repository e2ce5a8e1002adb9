"""``cacto export``: a checkpoint's actor and critic as ONNX, TorchScript, torch.export or CasADi."""

from __future__ import annotations

from pathlib import Path

import typer

from cacto_cli.commands._app import app, run_command


@app.command("export")
def export_command(
    run_dir: Path = typer.Argument(..., help="Run directory written by cacto train.", show_default=False),
    fmt: str = typer.Option(..., "--format", help="onnx | torchscript | pt2 | casadi.", show_default=False),
    checkpoint: str = typer.Option(
        "latest", "--checkpoint", help="Checkpoint to export: its number of updates, or latest."
    ),
    what: str = typer.Option("both", "--what", help="actor | critic | both."),
    out: Path | None = typer.Option(
        None, "--out", help="Output directory (default RUN_DIR/export/<checkpoint>/).", show_default=False
    ),
) -> None:
    """Export a checkpoint's actor and/or critic; each file takes the raw augmented state (x, t).

    Next to each file goes FILE.json: shapes, names, normalization, checkpoint, measured deviation.
    """
    from cacto_cli.export.core import export_run  # torch loads only when a command needs it

    written = run_command(export_run, run_dir, checkpoint, fmt, what, out, report=typer.echo)
    typer.echo(f"wrote {len(written)} files to {written[0].parent}")
