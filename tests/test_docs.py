"""The documentation against the code: the README is a front page (at most 300 lines, `.ci/run`'s test
command verbatim, a link to every document in docs/); every key the scenario schema accepts, and every
value a named key accepts (graph kinds, integrators, robot models, laws, ...), is in the keys document
(docs/scenarios.md), which lists no key the schema lacks; every sweep-file key is in docs/sweeps.md;
every relative link in README.md and docs/*.md points to a file (and heading) that exists; the README's
table of verbs lists exactly the command's verbs, and no document names a `jaxsync VERB` the command lacks.

Cheap: reads files and walks the schema's data structure (jaxsync/scenario/schema.py); nothing compiles.
"""
import pathlib
import re

import pytest

from jaxsync import graphs
from jaxsync.control import concurrent, extension
from jaxsync.robots import MODELS
from jaxsync.scenario import _build, schema
from jaxsync.sim import INTEGRATORS
from jaxsync.sweep import spec as sweep_spec

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
KEYS_DOC = DOCS / "scenarios.md"
SWEEPS_DOC = DOCS / "sweeps.md"
MAX_README_LINES = 300
KEYS_BEGIN, KEYS_END = "<!-- keys: checked against", "<!-- keys: end -->"
INDEX = "N"  # a list index in a key path, as the keys document writes it: groups.N.name


# ----------------------------------------------------------------------------- the schema's keys


def _walk(kind, path):
    """Every key path under ``kind``: its values, its lists and open tables (any key) as one path each,
    and the keys of a list's items below ``path.N``."""
    join = (lambda k: f"{path}.{k}" if path else str(k))
    if isinstance(kind, schema.Table):
        if kind.keys is None:  # an open table (robot.params): its names are the model's
            yield path
            return
        for k, sub in kind.keys.items():
            yield from _walk(sub, join(k))
    elif isinstance(kind, schema.ListOf):
        yield path
        yield from _walk(kind.item, join(INDEX)) if isinstance(kind.item, (schema.Table, schema.ListOf)) else ()
    elif isinstance(kind, schema.AnyOf):
        seen = set()
        for sub in kind.kinds:
            for p in _walk(sub, path):
                if p not in seen:
                    seen.add(p)
                    yield p
    else:
        yield path


def schema_keys():
    """Every key path the scenario schema accepts, in schema order (duplicates dropped)."""
    return list(dict.fromkeys(p for p in _walk(schema.SCENARIO, "") if p))


def _schema_choices(kind, path, out):
    """{key path: choices} of every string key whose choices the schema itself lists."""
    if isinstance(kind, schema.Table) and kind.keys is not None:
        for k, sub in kind.keys.items():
            _schema_choices(sub, f"{path}.{k}" if path else k, out)
    elif isinstance(kind, schema.ListOf):
        _schema_choices(kind.item, f"{path}.{INDEX}", out)
    elif isinstance(kind, schema.Str) and kind.choices is not None:
        out[path] = tuple(kind.choices() if callable(kind.choices) else kind.choices)
    return out


def named_values():
    """(key, value) of every value a named key accepts: the schema's own choices and those the builders
    define (the schema leaves `graph.kind`, `sim.integrator`, `robot.model`, `law`, `follow.qdd` to them)."""
    choices = {k: v for k, v in _schema_choices(schema.SCENARIO, "", {}).items() if not k.startswith(f"groups.{INDEX}.")}
    choices.update({
        "graph.kind": tuple(graphs.GRAPH_KINDS),
        "sim.integrator": tuple(INTEGRATORS),
        "robot.model": tuple(MODELS) + tuple(getattr(_build, "_LAZY_BACKENDS", {})),
        "law": tuple(extension.LAWS),
        "follow.qdd": tuple(concurrent.QDD_MODES),
    })
    return [(k, v) for k, vs in choices.items() for v in vs]


# ----------------------------------------------------------------------------- reading the documents


def keys_region(text):
    """The part of the keys document between its markers (the tables the test reads)."""
    begin, end = text.find(KEYS_BEGIN), text.find(KEYS_END)
    assert begin >= 0 and end > begin, f"the keys document lacks its markers {KEYS_BEGIN!r} … {KEYS_END!r}"
    return text[begin:end]


def table_rows(text):
    """{key: row} for every Markdown table row of ``text``: each `key` in its first column, its whole line."""
    rows = {}
    for line in text.splitlines():
        cells = line.strip().split("|")
        if len(cells) < 3 or not line.strip().startswith("|") or set(cells[1].strip()) <= set("-: "):
            continue
        for key in re.findall(r"`([^`]+)`", cells[1]):
            rows[key] = line
    return rows


def undocumented(keys, rows):
    """The keys among ``keys`` that ``rows`` does not document.  A list item's key (``P.N.rest``) is also
    documented by the key it mirrors in the table holding the list: groups.N.gains.k1 by gains.k1,
    graph.schedule.N.kind by graph.kind (the items take the same keys)."""
    missing = []
    for key in keys:
        k = key
        while k not in rows and f".{INDEX}." in k:
            head, _, rest = k.partition(f".{INDEX}.")
            parent = head.rpartition(".")[0]
            k = f"{parent}.{rest}" if parent else rest
        if k not in rows:
            missing.append(key)
    return missing


def missing_values(pairs, rows):
    """The (key, value) pairs whose value is not written, as "value", in the row of its key."""
    return [(k, v) for k, v in pairs if k not in rows or f'"{v}"' not in rows[k]]


_FENCE = re.compile(r"^```.*?^```", re.M | re.S)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"\[[^\]\n]*\]\(([^)\s]+)\)")


def _slug(heading):
    """A heading's anchor as GitHub makes it: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"`|\*\*|\*", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def broken_links(path, text):
    """The relative links of Markdown ``text`` (read from ``path``) to a file or heading that does not exist."""
    bad = []
    prose = _CODE.sub("", _FENCE.sub("", text))
    for target in _LINK.findall(prose):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:: not a file of the repository
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == ".md":
            headings = re.findall(r"^#+ (.+)$", _FENCE.sub("", dest.read_text()), re.M)
            if anchor not in {_slug(h) for h in headings}:
                bad.append(target)
    return bad


def _docs():
    return sorted(DOCS.glob("*.md"))


# ----------------------------------------------------------------------------- the README, a front page


def too_long(text):
    """The line count of a README over MAX_README_LINES, else None."""
    n = len(text.splitlines())
    return n if n > MAX_README_LINES else None


def test_readme_is_a_front_page_of_at_most_300_lines():
    n = too_long(README.read_text())
    assert n is None, f"README.md has {n} lines; move detail into docs/ (at most {MAX_README_LINES})"


def test_readme_holds_the_ci_test_command_verbatim_as_its_second_command():
    ci = [x for x in (ROOT / ".ci" / "run").read_text().splitlines() if "-m pytest" in x and not x.startswith("#")]
    assert ci, ".ci/run runs no pytest command"
    blocks = re.findall(r"```bash\n(.*?)\n```", README.read_text(), re.S)
    assert len(blocks) >= 2 and blocks[1] in ci, (blocks[:2], ci)
    assert "jaxsync run four-robot --out runs/four-robot" in blocks[0]


def test_readme_links_every_document():
    linked = {(README.parent / t.partition("#")[0]).resolve() for t in _LINK.findall(README.read_text())}
    assert _docs(), "docs/ holds no document"
    unlinked = [d.name for d in _docs() if d.resolve() not in linked]
    assert not unlinked, f"README.md links none of docs/{unlinked}"


def _command_verbs():
    from jaxsync import cli

    return set(next(a for a in cli.build_parser()._actions if a.dest == "verb").choices)


def named_verbs(text):
    """The verbs a Markdown text runs or names: `jaxsync VERB` inline, and command lines in its code blocks
    (``jaxsync estimate: …``, a message's prefix, is no verb)."""
    inline = re.findall(r"`(?:\.venv/bin/)?jaxsync ([a-z][a-z-]*)\b(?!:)", text)
    blocks = "\n".join(_FENCE.findall(text))
    commands = re.findall(r"^\s*(?:\.venv/bin/)?jaxsync ([a-z][a-z-]*)\b(?!:)", blocks, re.M)
    return set(inline) | set(commands)


def test_the_readme_verbs_table_lists_exactly_the_commands_verbs():
    text = README.read_text()
    section = text[text.index("## The verbs"):]
    section = section[:section.index("\n## ")]
    rows = re.findall(r"^\| `jaxsync ([a-z-]+)", section, re.M)
    assert sorted(rows) == sorted(_command_verbs()), rows


@pytest.mark.parametrize("path", [README] + _docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_documents_name_no_verb_the_command_lacks(path):
    unknown = named_verbs(path.read_text()) - _command_verbs()
    assert not unknown, f"{path.name} names jaxsync verbs that do not exist: {sorted(unknown)}"
    assert named_verbs("`jaxsync bench` and\n```bash\n.venv/bin/jaxsync bogus --x\n```\n`jaxsync estimate: 5 s`") == {
        "bench", "bogus"}


# ----------------------------------------------------------------------------- every key, in one place


SCHEMA_KEYS = schema_keys()
NAMED = named_values()


def test_the_schema_walk_finds_every_kind_of_key():
    """The walk is not vacuous: values, open tables, lists, list items and the keys the ticket named."""
    for key in ("sim.dt", "robot.params", "graph.kind", "graph.schedule", f"graph.schedule.{INDEX}.t", "groups",
                f"groups.{INDEX}.name", f"groups.{INDEX}.follow.map", "delay.T", "law"):
        assert key in SCHEMA_KEYS, key
    assert ("graph.kind", "inline") in NAMED and ("sim.dtype", "float64") in NAMED and ("robot.model", "mjcf") in NAMED


@pytest.mark.parametrize("key", SCHEMA_KEYS)
def test_every_schema_key_is_in_the_keys_document(key):
    rows = table_rows(keys_region(KEYS_DOC.read_text()))
    assert not undocumented([key], rows), f"scenario key '{key}' is not documented in {KEYS_DOC.relative_to(ROOT)}"


def test_the_keys_document_lists_no_key_the_schema_lacks():
    rows = table_rows(keys_region(KEYS_DOC.read_text()))
    extra = sorted(set(rows) - set(SCHEMA_KEYS))
    assert not extra, f"listed in docs/scenarios.md but not keys of jaxsync/scenario/schema.py: {extra}"


@pytest.mark.parametrize("key,value", NAMED, ids=[f"{k}={v}" for k, v in NAMED])
def test_every_named_value_is_in_its_keys_row(key, value):
    rows = table_rows(keys_region(KEYS_DOC.read_text()))
    assert not missing_values([(key, value)], rows), f'{key} = "{value}" is accepted but not in its row of docs/scenarios.md'


def test_every_sweep_file_key_is_in_the_sweeps_document():
    text = SWEEPS_DOC.read_text()
    rows = table_rows(text)
    missing = [k for k in sweep_spec.TOP_KEYS if k not in rows]
    assert not missing, f"sweep-file keys missing from docs/sweeps.md's table: {missing}"
    spans = " ".join(_CODE.findall(text))
    missing = [k for k in sweep_spec.RANGE_KEYS if not re.search(rf"\b{k}\b", spans)]
    assert not missing, f"axis range fields missing from docs/sweeps.md: {missing}"


# ----------------------------------------------------------------------------- links


@pytest.mark.parametrize("path", [README] + _docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    bad = broken_links(path, path.read_text())
    assert not bad, f"{path.relative_to(ROOT)}: links to nothing: {bad}"


# ----------------------------------------------------------------------------- the checks bite


OLD_KEYS_TABLE = """| key | meaning | default |
|---|---|---|
| `sim.dt` | step [s] | 0.01 |
| `graph.kind` | `"ring"`, `"chain"` (inline, Corollary "CorollaryInline"), `"directed-ring"`, `"complete"`, `"edges"` | `"ring"` |
| `[[groups]]` | several groups | one group from the top-level tables |
"""


def test_the_checks_catch_what_the_old_readme_lacked(tmp_path):
    """The README before issue 27: its keys table left out graph.kind = "inline" and the extension keys
    (in a table of their own, without a default column), and named `[[groups]]`, not a key."""
    rows = table_rows(OLD_KEYS_TABLE)
    assert ("graph.kind", "inline") in missing_values(NAMED, rows)
    assert ("graph.kind", "ring") not in missing_values(NAMED, rows)
    assert {"law", "sim.seeds", f"groups.{INDEX}.name"} <= set(undocumented(SCHEMA_KEYS, rows))
    assert "sim.dt" not in undocumented(SCHEMA_KEYS, rows)
    assert set(rows) - set(SCHEMA_KEYS) == {"[[groups]]"}
    assert undocumented([f"groups.{INDEX}.graph.schedule.{INDEX}.kind"], {"graph.kind": ""}) == []
    page = tmp_path / "page.md"
    page.write_text("# Top\n\n[here](page.md#top) [gone](docs/nothing.md) [x](page.md#nowhere) `[c](skipped.md)`\n"
                    "```\n[in a block](skipped.md)\n```\n[web](https://example.org)\n")
    assert broken_links(page, page.read_text()) == ["docs/nothing.md", "page.md#nowhere"]
    assert too_long("line\n" * 582) == 582 and too_long("line\n" * MAX_README_LINES) is None  # the old README: 582 lines


def test_the_layout_table_names_every_module_and_only_existing_ones():
    """docs/layout.md's table is checked against the tree: every module of jaxsync/ is named there (as its path, its
    file name or its name in a folder's row), and every `jaxsync/...` path it names exists."""
    import re

    table = (ROOT / "docs" / "layout.md").read_text().split("## Design choices")[0]
    missing = []
    for f in sorted((ROOT / "jaxsync").rglob("*.py")):
        if f.name in ("__init__.py", "__main__.py"):
            continue
        rel = f.relative_to(ROOT / "jaxsync")
        if not any(x in table for x in (f"`jaxsync/{rel.as_posix()}`", f"`{f.name}`", f"`{f.stem}`")):
            missing.append(rel.as_posix())
    assert not missing, f"modules not in docs/layout.md: {missing}"
    for path in re.findall(r"`(jaxsync/[^`]*)`", table):
        assert (ROOT / path.rstrip("/")).exists(), path
