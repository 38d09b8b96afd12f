"""cladp-verify: verification of concurrent-learning approximate optimal regulation
controllers (Kamalapurkar, Walters, Dixon) on plants delivered as FMUs.

The Python API::

    import cladp_verify as cv
    scn = cv.load("scenarios/paper_two_state.toml", ["duration=5"])
    res = cv.run(scn)                 # gates and verification evaluated; nothing written
    res.to_pandas()                   # named columns with units
    res.plot()                        # matplotlib, names and units on the axes
    res.save("reports/flagship")      # results.json, series, maps, report.html
    res.report("flagship.html")       # one self-contained HTML report
    cv.export_policy("reports/flagship", "policy.fmu")              # the learned policy as an FMU
    cv.export_controller(scn, "controller.fmu", ssp="loop.ssp")     # the learning controller
"""

__version__ = "0.1.0"

__all__ = ["load", "run", "export_policy", "export_controller", "Results", "__version__"]


def load(path, overrides=None):
    """Read and validate a scenario file (``overrides``: ``--set`` items such as
    ``"gains.eta_c2=2.0"``); returns a :class:`cladp_verify.scenario.Scenario`."""
    from .scenario import load as _load
    return _load(path, overrides)


def run(scenario, overrides=None, verification=None, progress=None):
    """Run a scenario (a :class:`Scenario` or a path) and judge it: the reference, the
    simulation, the verification engine (when enabled, or ``verification=True``), the
    optimal-control reference, every gate. Returns :class:`Results`; nothing is written."""
    from . import pipeline
    if not hasattr(scenario, "config"):
        scenario = load(scenario, overrides)
    return pipeline.run(scenario, verification=verification, progress=progress, overrides=overrides)


def export_policy(results_dir, out, fmi=2, ssp=None):
    """The learned policy of the run saved in ``results_dir`` as the FMU ``out`` (FMI 2.0,
    or 3.0 with ``fmi=3``; Model Exchange and Co-Simulation), and with ``ssp`` the closed
    loop with the plant as that SSP file. Returns the FMU's path."""
    from . import export
    loaded = export.run(results_dir)
    path = export.write_policy(*loaded, out, fmi=fmi)
    if ssp is not None:
        export.policy_ssp(loaded, ssp, policy=path if fmi == 2 else None)
    return path


def export_controller(scenario, out, fmi=2, ssp=None, overrides=None):
    """The learning controller of a scenario (a :class:`Scenario` or a path, with
    ``overrides``) as the Co-Simulation FMU ``out`` (FMI 2.0, or 3.0 with ``fmi=3``), and
    with ``ssp`` the closed loop with the plant as that SSP file. Returns the FMU's path."""
    from . import export
    if not hasattr(scenario, "config"):
        scenario = load(scenario, overrides)
    path = export.learning_fmu(scenario, out, fmi=fmi)
    if ssp is not None:
        export.learning_ssp(scenario, ssp, controller=path if fmi == 2 else None)
    return path


def __getattr__(name):
    if name == "Results":
        from .results import Results
        return Results
    raise AttributeError(f"module 'cladp_verify' has no attribute {name!r}")
