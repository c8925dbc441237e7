"""`wavebench energy fit`: reduce FASTSim vehicles to a pfm-v2 family file (docs/energy-models.md, "Reduction from FASTSim")."""

from __future__ import annotations

import shlex
from pathlib import Path

import typer

from wavebench import exit_codes


def register(energy_app: typer.Typer) -> None:
    """Add the ``fit`` sub-command to the ``energy`` command group."""

    @energy_app.command("fit")
    def fit(
        vehicle: list[str] = typer.Option([], "--vehicle", "-v",
                                          help="A FASTSim 2.1.5 vehicle: a shipped name (2016_TOYOTA_Corolla_4cyl_2WD, "
                                               "or its title) or a FASTSim 2 .yaml vehicle file. Repeat for a family "
                                               "of several classes. --list shows the shipped ones."),
        out: Path | None = typer.Option(None, "--out", "-o", help="Family file to write (JSON)."),
        family: str | None = typer.Option(None, "--family",
                                          help="Family id (default fastsim-<class>, or fastsim-<class>-and-<n> "
                                               "for several vehicles)."),
        grid: str = typer.Option("fine", "--grid", help="Sampling grid: coarse (seconds) or fine (the "
                                 "documented fit)."),
        cycles: str = typer.Option("udds,hwfet,us06,wltc", "--cycles",
                                   help="Drive cycles to compare FASTSim and the fit on after fitting "
                                        "('' for none)."),
        list_vehicles: bool = typer.Option(False, "--list", help="List FASTSim's shipped vehicles and cycles, and exit."),
    ) -> None:
        """Fit the pfm-v2 form to FASTSim vehicles and write a family file.

        Examples:

        \b
          wavebench energy fit --vehicle 2016_TOYOTA_Corolla_4cyl_2WD --out corolla.json
          wavebench energy fit -v 2016_TOYOTA_Corolla_4cyl_2WD -v 2017_Toyota_Highlander_3.5_L
          -v 2017_Ford_F-150_Ecoboost --family fastsim-3 --out fastsim-3.json

        Progress goes to stderr; the fit statistics and the cycle errors to stdout. Exit status 1
        when FASTSim is missing or the fit fails, 2 for a usage error (an unknown vehicle, grid or cycle).
        """
        from wavebench.energy.families import FamilyError, load_family
        from wavebench.energy.fit.cycles import GRIDS
        from wavebench.energy.fit.fastsim_runner import FastsimMissing, FastsimVehicleError
        from wavebench.energy.fit.fitting import build_family, fit_vehicle, write_family

        if list_vehicles:
            _print_shipped()
            return
        if not vehicle or out is None:
            typer.echo("error: --vehicle and --out are required (--list shows FASTSim's vehicles)", err=True)
            raise typer.Exit(exit_codes.USAGE)
        if grid not in GRIDS:
            raise typer.BadParameter(f"unknown grid {grid!r}; known: {', '.join(GRIDS)}", param_hint="--grid")
        names = [c.strip() for c in cycles.split(",") if c.strip()]
        args = [a for v in vehicle for a in ("--vehicle", v)] + ["--grid", grid] + (["--family", family] if family else [])
        fits = []
        try:
            for name in vehicle:
                fits.append(fit_vehicle(name, grid, names, progress=lambda msg: typer.echo(msg, err=True)))
            doc = build_family(fits, family, command=shlex.join(args))
        except FastsimMissing as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        except (FastsimVehicleError, KeyError, ValueError) as exc:
            typer.echo(f"error: {exc.args[0] if exc.args else exc}", err=True)
            raise typer.Exit(exit_codes.USAGE) from None
        path = write_family(doc, out)
        try:
            loaded = load_family(path)
        except FamilyError as exc:  # the registry refuses what the fit wrote: a bug here, say so plainly
            typer.echo(f"error: the family written does not load: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        typer.echo(f"wrote {path}: family {loaded.id} ({loaded.form.id}), {len(loaded.models)} class(es), "
                   f"{len(loaded.checks)} check values verified by the registry")
        for f in fits:
            s = f.stats
            typer.echo(f"  {f.class_id} <- FASTSim '{f.vehicle.name}' ({f.vehicle.fuel}, {f.vehicle.mass_kg:.0f} kg): "
                       f"{s['samples']} steps, rmse {s['rmse_gps']:.4f} g/s, r2 {s['r2']:.4f}, fit {f.seconds:.1f} s")
            for r in f.cycles:
                typer.echo(f"    {r['cycle']:<6} FASTSim {r['fastsim_g']:8.1f} g  model {r['model_g']:8.1f} g  "
                           f"{r['error_pct']:+6.2f} %")


def _print_shipped() -> None:
    from wavebench.energy.fit.fastsim_runner import FastsimMissing, cycle_names, list_vehicles

    try:
        vehicles = list_vehicles()
        names = cycle_names()
    except FastsimMissing as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exit_codes.FAILED) from None
    typer.echo("FASTSim 2.1.5 vehicles (--vehicle NAME; pfm-v2 fits the conventional ones):")
    for v in vehicles:
        typer.echo(f"  {v.name:<34} {v.title:<36} {v.powertrain:<5} {v.fuel:<9} {v.mass_kg:7.0f} kg")
    typer.echo("drive cycles (--cycles): " + ", ".join(names))
