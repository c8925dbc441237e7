"""`wavebench stability`: where a car-following model is string-unstable."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from wavebench.options import JSON_HELP, parse_param_pairs


def register(app: typer.Typer) -> None:
    """Add the ``stability`` sub-command to ``app``."""

    @app.command("stability")
    def stability(
        model: str = typer.Option("idm", "--model", "-m", help="Registered car-following model."),
        param: list[str] = typer.Option([], "--param", "-p", help="Model parameter override K=V (repeatable)."),
        vehicle_length: float = typer.Option(5.0, "--vehicle-length", help="[m] vehicle length for densities."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
        plot_file: Path | None = typer.Option(None, "--plot", help="Write a plot: .png (matplotlib) or .html (Plotly)."),
    ) -> None:
        """Linear string stability of a car-following model along its equilibrium branch.

        Prints the equilibrium speeds [m/s] and densities [veh/km per lane] at which small
        perturbations grow into stop-and-go waves (lambda = alpha2^2 - alpha3^2 - 2 alpha1 < 0).

        Examples:

          wavebench stability

          wavebench stability -m idm -p T=1.5 --json --plot stability.html
        """
        from wavebench.sim.car_following import MODELS, make_model_params
        from wavebench.sim.stability import analyze, plot

        overrides = parse_param_pairs(param)
        if model not in MODELS:
            raise typer.BadParameter(f"unknown model {model!r}; known: {', '.join(sorted(MODELS))}",
                                     param_hint="--model")
        try:
            params = make_model_params(model, overrides)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--param") from None
        try:
            report = analyze(model, params, vehicle_length=vehicle_length)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None
        if plot_file is not None:
            plot(report, plot_file)
        if as_json:
            data = report.to_dict()
            if plot_file is not None:
                data["plot"] = str(plot_file)
            typer.echo(json.dumps(data))
            return
        _print_summary(report, plot_file)


def _print_summary(report, plot_file: Path | None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    table = Table(title=f"String stability of {report.model}", show_header=False)
    table.add_row("parameters", ", ".join(f"{k}={v:g}" for k, v in vars(report.params).items()))
    if report.string_unstable:
        lo, hi = report.unstable_speed_range_m_per_s
        rho_lo, rho_hi = report.unstable_density_range_veh_per_km
        table.add_row("unstable speeds", f"[red]{lo:.2f} - {hi:.2f} m/s[/red]")
        table.add_row("unstable densities", f"[red]{rho_lo:.1f} - {rho_hi:.1f} veh/km per lane[/red]")
        if len(report.unstable_speed_bands) > 1:
            table.add_row("bands", "; ".join(f"{a:.2f}-{b:.2f} m/s" for a, b in report.unstable_speed_bands))
    else:
        table.add_row("verdict", "[green]string stable at every equilibrium speed[/green]")
    table.add_row("min lambda", f"{report.lam.min():.4g} 1/s^2")
    table.add_row("max |F(i omega)|", f"{report.max_amplification.max():.4f}")
    if plot_file is not None:
        table.add_row("plot", escape(str(plot_file)))
    console.print(table)
