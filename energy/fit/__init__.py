"""Model reduction from FASTSim: fit the pfm-v2 form to a detailed powertrain model, and validate it on drive cycles.

The seed paper (Lee et al. 2021, DICPS, section 3) reduced Autonomie vehicle models to fitted
polynomials and validated them within 4 % on drive cycles (its Table 1). This subpackage does the
same with NREL's open FASTSim 2.1.5 (the optional extra ``wavebench[fit]``):

- ``wavebench.energy.fit.fastsim_runner``: FASTSim's vehicles and drive cycles, one run over a trace;
- ``wavebench.energy.fit.cycles``: the synthetic cycles the fit samples FASTSim with;
- ``wavebench.energy.fit.fitting``: the fit itself and the family file it writes (``wavebench energy fit``);
- ``wavebench.energy.fit.validate``: FASTSim vs the reduced model on drive cycles (``wavebench energy validate``).

Nothing here imports FASTSim until a function runs it. Documented in ``docs/energy-models.md, "Reduction from FASTSim"``.
"""
