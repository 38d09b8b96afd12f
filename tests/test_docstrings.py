"""The public API documented in numpydoc form (issue 29): every parameter of every public
callable of ``cladp_verify`` (the names of ``__all__``, and the public methods of its
classes) is documented in a Parameters section of its docstring, nothing is documented that
the signature does not have, a callable that returns something has a Returns section, and
the exceptions of a Raises section exist. As python-control's docstring test does, but the
check fails instead of warning, and it is itself checked on functions that break each rule.
"""
from __future__ import annotations

import builtins
import importlib
import inspect
import re

import pytest

import cladp_verify as cv

ORDER = ("Parameters", "Attributes", "Returns", "Yields", "Receives", "Other Parameters", "Raises", "Warns",
         "Warnings", "See Also", "Notes", "References", "Examples")
ENTRY = re.compile(r"^(\*{0,2}\w+(?:, \*{0,2}\w+)*) : \S")         # "name : type", "a, b : float"


def sections(doc: str) -> dict[str, list[str]]:
    """The docstring's sections by title (a title line underlined with as many dashes),
    each its lines; the text before the first title is the summary and extended part."""
    lines = doc.splitlines()
    out: dict[str, list[str]] = {"": []}
    title = ""
    k = 0
    while k < len(lines):
        if k + 1 < len(lines) and lines[k].strip() and re.fullmatch(r"-{3,}", lines[k + 1]) \
                and len(lines[k + 1]) == len(lines[k]):
            title = lines[k]
            if title in out:
                raise AssertionError(f"section {title!r} twice")
            out[title] = []
            k += 2
            continue
        out[title].append(lines[k])
        k += 1
    return out


def entries(lines: list[str]) -> list[str]:
    """The names of the entries of a Parameters-like section (its unindented lines), each
    written ``name : type``; a line there of any other form is a fault."""
    names = []
    for line in lines:
        if not line.strip() or line.startswith(" "):
            continue
        m = ENTRY.match(line)
        if not m:
            raise AssertionError(f"entry {line!r} is not 'name : type'")
        names += [n.lstrip("*") for n in m.group(1).split(", ")]
    return names


def exception(name: str) -> type:
    if hasattr(builtins, name):
        return getattr(builtins, name)
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def faults(name: str, obj, parameters: str | tuple[str, ...] = "Parameters", attribute: bool = False) -> list[str]:
    """What is wrong with the docstring of the callable ``obj`` (empty when nothing);
    a class's constructor arguments may be documented as Attributes (a dataclass), and a
    property (``attribute``) is described as the value it is, without a Returns section."""
    doc = inspect.getdoc(obj)
    if not doc:
        return [f"{name}: no docstring"]
    try:
        secs = sections(doc)
    except AssertionError as e:
        return [f"{name}: {e}"]
    found: list[str] = []
    summary = "\n".join(secs[""]).strip().split("\n\n")[0]
    if not summary.endswith("."):
        found.append(f"{name}: the summary {summary[:40]!r}... does not end with a period")
    titles = [t for t in secs if t]
    unknown = [t for t in titles if t not in ORDER]
    if unknown:
        found.append(f"{name}: unknown sections {unknown}")
    elif titles != sorted(titles, key=ORDER.index):
        found.append(f"{name}: sections {titles} not in numpydoc's order")
    target = obj.__init__ if inspect.isclass(obj) else obj
    wanted = [p for p in inspect.signature(target).parameters if p not in ("self", "cls")]
    try:
        documented = [n for t in ((parameters,) if isinstance(parameters, str) else parameters) if t in secs
                      for n in entries(secs[t])]
    except AssertionError as e:
        return found + [f"{name}: {e}"]
    found += [f"{name}: parameter {p!r} is not documented" for p in wanted if p not in documented]
    found += [f"{name}: {n!r} is documented but not a parameter" for n in documented if n not in wanted]
    if not inspect.isclass(obj) and not attribute:
        returns = inspect.signature(obj).return_annotation
        if returns not in (None, "None", inspect.Signature.empty) and "Returns" not in secs:
            found.append(f"{name}: returns {returns} but has no Returns section")
    for line in secs.get("Raises", []):
        if line.strip() and not line.startswith(" "):
            try:
                ok = issubclass(exception(line.strip()), BaseException)
            except (ImportError, AttributeError):
                ok = False
            if not ok:
                found.append(f"{name}: raises {line.strip()!r}, which is no exception class")
    return found


def public() -> list:
    """``(name, callable, section titles for its arguments, whether a property)`` of every
    public callable: the functions and classes of ``__all__`` and the public methods and
    properties of those classes."""
    out: list = []
    for name in cv.__all__:
        obj = getattr(cv, name)
        if inspect.isfunction(obj):
            out.append((f"cv.{name}", obj, "Parameters", False))
        elif inspect.isclass(obj):
            out.append((f"cv.{name}", obj, ("Parameters", "Attributes"), False))
            for member, raw in vars(obj).items():
                if member.startswith("_"):
                    continue
                fn = raw.__func__ if isinstance(raw, (classmethod, staticmethod)) else raw
                if inspect.isfunction(fn):
                    out.append((f"cv.{name}.{member}", fn, "Parameters", False))
                elif isinstance(raw, property):
                    out.append((f"cv.{name}.{member}", raw.fget, "Parameters", True))
    from cladp_verify import results
    out.append(("cv.results.load", results.load, "Parameters", False))    # in the user guide's API
    return out


def test_the_public_api_is_what_is_checked():
    names = {n for n, *_ in public()}
    assert {"cv.load", "cv.run", "cv.export_policy", "cv.export_controller", "cv.Results", "cv.Results.plot",
            "cv.Results.save", "cv.Results.to_pandas", "cv.Results.passed", "cv.Results.from_dict",
            "cv.results.load", "cv.Scenario", "cv.Scenario.from_dict", "cv.Scenario.replace", "cv.Scenario.to_toml"
            } <= names
    assert set(cv.__all__) - {"__version__"} <= {n.split(".")[1] for n in names}


@pytest.mark.parametrize("name, obj, parameters, attribute", [pytest.param(*c, id=c[0]) for c in public()])
def test_every_parameter_is_documented(name, obj, parameters, attribute):
    assert faults(name, obj, parameters, attribute) == []


GOOD = """Save a run.

    Parameters
    ----------
    path : str
        Where.
    fmt : {"npz", "csv"}, default "npz"
        How.

    Returns
    -------
    int

    Raises
    ------
    cladp_verify.errors.InputError
        Bad path.
    """


def documented(doc: str, returns: bool = True):
    """A function of ``(path, fmt="npz")`` with the docstring ``doc``."""
    def save(path: str, fmt: str = "npz") -> int:
        return 0

    def save_none(path: str, fmt: str = "npz") -> None:
        pass
    fn = save if returns else save_none
    fn.__doc__ = doc
    return fn


@pytest.mark.parametrize("change, returns, fault", [
    (("", ""), True, None),
    (("    fmt : {", "    other : {"), True,
     ["parameter 'fmt' is not documented", "'other' is documented but not a parameter"]),
    (("    fmt : {", "    fmt: {"), True, ["entry 'fmt: {\"npz\", \"csv\"}, default \"npz\"' is not 'name : type'"]),
    (("    Returns\n    -------\n    int\n\n", ""), True, ["returns int but has no Returns section"]),
    (("    Returns\n    -------\n    int\n\n", ""), False, None),
    (("errors.InputError", "errors.NoSuchError"), True,
     ["raises 'cladp_verify.errors.NoSuchError', which is no exception class"]),
    (("Save a run.", "Save a run"), True, ["the summary 'Save a run'... does not end with a period"]),
    (("Returns\n    -------", "Notes\n    -----"), False, ["sections ['Parameters', 'Notes', 'Raises'] not in numpydoc's order"]),
    (("Raises\n    ------", "Parameters\n    ----------"), True, ["section 'Parameters' twice"]),
    (("Raises\n    ------", "Rises\n    -----"), True, ["unknown sections ['Rises']"]),
])
def test_the_check_finds_each_fault(change, returns, fault):
    """Each rule fails a docstring that breaks it (and only that one): the check can fail."""
    fn = documented(GOOD.replace(*change), returns)
    assert faults("f", fn) == [f"f: {f}" for f in fault or []]
