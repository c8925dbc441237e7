"""`wavebench energy`: the energy-model families: list them, show one, validate a family file."""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, header, table_console

energy_app = typer.Typer(
    help=("Energy-model families: each is one JSON file (docs/energy-models.md, 'Family files'). The "
          "packaged ones and every file in $WAVEBENCH_ENERGY_MODELS are loaded.\n\n"
          "Example:\n\n"
          "  wavebench energy show pfm-v2 --json"),
    no_args_is_help=True,
)

_MODELS_DIR = typer.Option(None, "--models-dir", help="Directory of extra family files "
                           "(default: $WAVEBENCH_ENERGY_MODELS).")
_JSON = typer.Option(False, "--json", help=JSON_HELP)


def _registry(models_dir: Path | None):
    from wavebench.energy.families import ENV_VAR, FamilyError, load_registry

    directory = models_dir or os.environ.get(ENV_VAR) or None
    try:
        return load_registry(directory)
    except FamilyError as exc:  # a bad family file in the directory: reported, not a usage error
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exit_codes.FAILED) from None


def _family_summary(fam: Any) -> dict[str, Any]:
    return {"family": fam.id, "title": fam.title, "form": fam.form.id, "content_hash": fam.content_hash,
            "tag": fam.tag, "origin": fam.origin, "classes": list(fam.models),
            "distributions": [d.id for d in fam.distributions], "fleet_distribution": fam.fleet_distribution.id}


@energy_app.command("list")
def list_families(models_dir: Path | None = _MODELS_DIR, as_json: bool = _JSON) -> None:
    """List the loaded families and the energy version they make.

    Examples:

      wavebench energy list

      wavebench energy list --models-dir families --json
    """
    from rich.table import Table

    reg = _registry(models_dir)
    if as_json:
        typer.echo(json.dumps({"energy_version": reg.version,
                               "families": [_family_summary(f) for f in reg.families.values()]}, indent=2))
        return
    table = Table(title=header(f"energy version {reg.version}"))
    for column in ("family", "form", "classes", "distributions", "hash", "from"):
        table.add_column(header(column))
    for fam in reg.families.values():
        table.add_row(*(header(str(v)) for v in (fam.id, fam.form.id, len(fam.models), len(fam.distributions),
                                                 fam.content_hash[:10], fam.origin)))
    table_console().print(table)


def _coefficients(model: Any) -> dict[str, Any]:
    names = model.form.coefficient_names(model.fuel)
    return {n: getattr(model.params, n) for n in names}


@energy_app.command("show")
def show(
    item: str = typer.Argument(..., help="A family id (pfm-v2), a model id (pfm-v2/midsize-suv) or a distribution id."),
    models_dir: Path | None = _MODELS_DIR,
    as_json: bool = _JSON,
) -> None:
    """Show a family (its classes and distributions), one model's coefficients, or a distribution's shares.

    Examples:

      wavebench energy show pfm-v2

      wavebench energy show pfm-v2/midsize-suv --json

      wavebench energy show fleet-mix-v1
    """
    from rich.markup import escape
    from rich.table import Table

    reg = _registry(models_dir)
    console = table_console()
    if item in reg.families:
        fam = reg.families[item]
        doc = {**_family_summary(fam), "source": fam.source, "reference": fam.reference, "options": fam.options,
               "models": [{"id": m.id, "title": m.title, "fuel": m.fuel.name, "mass_kg": m.mass_kg}
                          for m in fam.models.values()],
               "distribution_shares": {d.id: {"human": dict(d.human), "av": d.av, "truck": d.truck}
                                       for d in fam.distributions}}
        if as_json:
            typer.echo(json.dumps(doc, indent=2))
            return
        console.print(f"[bold]{escape(fam.id)}[/bold]: " + escape(
            f"{fam.title}\nform {fam.form.id} ({fam.form.title})\nhash {fam.content_hash}\nfrom {fam.origin}\n"
            f"source: {fam.source}\nreference: {fam.reference}"))
        if fam.options:
            console.print(escape(f"options: {json.dumps(fam.options)}"))
        models = Table(title="classes")
        for column in ("model id", "title", "fuel", "mass [kg]"):
            models.add_column(header(column))
        for m in fam.models.values():
            models.add_row(*(header(v) for v in (m.id, m.title, m.fuel.name, f"{m.mass_kg:g}")))
        console.print(models)
        dists = Table(title="distributions (the first is the family's fleet mix)")
        for column in ("id", "human vehicles [share]", "av", "truck"):
            dists.add_column(header(column))
        for d in fam.distributions:
            dists.add_row(*(header(v) for v in (d.id, ", ".join(f"{m} {100 * s:.2f} %" for m, s in d.human),
                                                d.av, d.truck)))
        console.print(dists)
    elif item in reg.models:
        m = reg.models[item]
        doc = {"id": m.id, "family": m.family, "title": m.title, "fuel": m.fuel.name, "mass_kg": m.mass_kg,
               "form": m.form.id, "coefficients": _coefficients(m)}
        if as_json:
            typer.echo(json.dumps(doc, indent=2))
            return
        console.print(f"[bold]{escape(m.id)}[/bold]: " + escape(f"{m.title}, {m.fuel.name}, {m.mass_kg:g} kg, "
                                                                 f"form {m.form.id}"))
        table = Table()
        table.add_column("coefficient")
        table.add_column("value", justify="right")
        for name, value in doc["coefficients"].items():
            table.add_row(header(name), header(repr(value)))
        console.print(table)
    elif item in reg.distributions:
        d = reg.distributions[item]
        doc = {"id": d.id, "family": d.family, "title": d.title, "human": dict(d.human), "av": d.av, "truck": d.truck}
        if as_json:
            typer.echo(json.dumps(doc, indent=2))
            return
        console.print(f"[bold]{escape(d.id)}[/bold] " + escape(f"({d.family}): {d.title}"))
        for model_id, share in d.human:
            console.print(escape(f"  human {100 * share:6.2f} %  {model_id}"))
        console.print(escape(f"  av             {d.av}\n  truck          {d.truck}"))
    else:
        typer.echo(f"error: {item!r} is neither a family ({', '.join(reg.families)}), a model nor a distribution "
                   "id; `wavebench energy list` lists them", err=True)
        raise typer.Exit(exit_codes.USAGE)


@energy_app.command("validate")
def validate(
    family: str = typer.Argument(..., help="A family file (family.json) or the id of a loaded family."),
    cycles: str | None = typer.Option(None, "--cycles", help="Also compare each class with the detailed model it was "
                                      "reduced from (FASTSim) over these drive cycles, e.g. udds,hwfet,us06,wltc "
                                      "(the paper's Table 1; needs wavebench[fit])."),
    models_dir: Path | None = _MODELS_DIR,
    as_json: bool = _JSON,
) -> None:
    """Check a family file: every key and coefficient, its check values, and that its ids are free.

    Exit status 1 when the family is not valid, 2 when FAMILY is neither a file nor a loaded family.

    Examples:

      wavebench energy validate f150.json

      wavebench energy validate f150.json --cycles udds,hwfet,us06,wltc
    """
    from wavebench.energy.families import FamilyError, load_family

    reg = _registry(models_dir)
    path = Path(family)
    try:
        fam = load_family(path) if path.suffix == ".json" or path.exists() else reg.families[family]
    except FamilyError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(exit_codes.FAILED) from None
    except KeyError:
        typer.echo(f"error: {family!r} is neither a file nor a loaded family ({', '.join(reg.families)})", err=True)
        raise typer.Exit(exit_codes.USAGE) from None
    loaded = reg.families.get(fam.id)
    if loaded is not None and loaded.content_hash != fam.content_hash:
        clash = [d.id for d in fam.distributions if d.id in reg.distributions]
        typer.echo(f"error: {fam.origin}: family {fam.id!r} is already defined by {loaded.origin} with other "
                   f"content; a changed number needs a new family id" + (f" (ids in use: {', '.join(clash)})" if clash else ""),
                   err=True)
        raise typer.Exit(exit_codes.FAILED)
    if loaded is None:
        taken = [d.id for d in fam.distributions if d.id in reg.distributions]
        if taken:
            typer.echo(f"error: {fam.origin}: distribution id(s) {', '.join(taken)} are already defined", err=True)
            raise typer.Exit(exit_codes.FAILED)
    doc: dict[str, Any] = {"ok": True, "family": fam.id, "form": fam.form.id, "origin": str(fam.origin),
                           "classes": len(fam.models), "distributions": len(fam.distributions),
                           "checks": len(fam.checks), "tag": fam.tag, "cycles": None}
    if not as_json:
        typer.echo(f"ok: {fam.id} ({fam.form.id}): {len(fam.models)} classes, {len(fam.distributions)} "
                   f"distributions, {len(fam.checks)} check values verified; energy version part {fam.tag}")
    if cycles:
        try:
            table = importlib.import_module("wavebench.energy.fit.validate")
        except ModuleNotFoundError as exc:
            typer.echo(f"error: --cycles needs FASTSim: pip install 'wavebench[fit]' ({exc})", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        try:
            rows = table.cycle_table(fam, [c.strip() for c in cycles.split(",") if c.strip()])
        except (ValueError, KeyError, ImportError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        if as_json:
            doc["cycles"] = rows
        else:
            typer.echo(table.format_table(rows))
    if as_json:
        from wavebench.options import print_json

        print_json(doc)


def register(app: typer.Typer) -> None:
    try:
        fit = importlib.import_module("wavebench.commands.energy_fit")
    except ModuleNotFoundError as exc:  # the reduction commands are not part of this tree
        if exc.name != "wavebench.commands.energy_fit":
            raise
    else:
        fit.register(energy_app)
    app.add_typer(energy_app, name="energy")
