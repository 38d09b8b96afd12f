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
"""

__version__ = "0.1.0"

__all__ = ["load", "run", "Results", "__version__"]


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


def __getattr__(name):
    if name == "Results":
        from .results import Results
        return Results
    raise AttributeError(f"module 'cladp_verify' has no attribute {name!r}")
