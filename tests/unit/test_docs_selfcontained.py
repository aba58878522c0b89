"""The documentation is self-contained and agrees with the code (docs/reference/).

- No file of the repository cites a document that is not in it: the old interface sketch
  and style notes kept outside it (see ``OUTSIDE_CITATION`` for how they were cited).
- Every relative link in README.md and docs/**/*.md points at a file that exists, and at
  a heading of that file when it names an anchor.
- docs/reference/cli.md names exactly the commands, sub-commands, options and exit
  statuses that ``uavlink COMMAND --help`` lists.
- docs/reference/report-json.md shows exactly the keys that the report has.
- docs/reference/zenoh-keys.md lists every key kind and every field of every payload type.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uavlink.analysis.report import RunData, compute_report
from uavlink.bus.channels import CHANNELS
from uavlink.bus.messages import PAYLOAD_TYPES, FormationCommand, LinkSample
from uavlink.cli import COMMANDS, main

REPO = Path(__file__).resolve().parents[2]
DOC_FILES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
CLI_PAGE = REPO / "docs" / "reference" / "cli.md"
REPORT_PAGE = REPO / "docs" / "reference" / "report-json.md"

# Spelled in two parts so that this file does not cite them itself.
OUTSIDE_CITATION = re.compile(r"\b" + "DES" + r"IGN\b|\b" + "STY" + r"LE\.md\b")
SKIPPED_DIRS = {".git", ".venv", "__pycache__", "logs", "build", "dist", "node_modules"}


def _repository_files() -> list[Path]:
    """The files of the repository: git's tracked and untracked-but-not-ignored files, or
    (outside a git checkout) every file below the root except caches and run output."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=REPO, capture_output=True, check=True, timeout=60,
        ).stdout  # fmt: skip
        return [REPO / name for name in out.decode().split("\0") if name]
    except (OSError, subprocess.SubprocessError):
        return [
            p
            for p in REPO.rglob("*")
            if p.is_file()
            and not any(
                part in SKIPPED_DIRS or part.endswith(".egg-info")
                for part in p.relative_to(REPO).parts
            )
        ]


def test_no_file_cites_a_document_outside_the_repository() -> None:
    hits = []
    files = [p for p in _repository_files() if p.is_file()]
    assert len(files) > 50, "the repository's file list looks wrong"
    for path in files:
        data = path.read_bytes()
        if b"\0" in data:
            continue  # binary (a PNG)
        text = data.decode("utf-8", errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            if OUTSIDE_CITATION.search(line):
                hits.append(f"{path.relative_to(REPO)}:{lineno}: {line.strip()}")
    assert not hits, "cites a file that is not in the repository:\n" + "\n".join(hits)


# -- links ---------------------------------------------------------------------------------

FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"`[^`]*`")
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _prose_lines(text: str) -> list[tuple[int, str]]:
    """Lines outside fenced code blocks, with inline code removed."""
    lines, in_fence = [], False
    for lineno, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        if not in_fence:
            lines.append((lineno, INLINE_CODE.sub("", line)))
    return lines


def heading_anchor(title: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    title = re.sub(r"`([^`]*)`", r"\1", title.strip()).lower()
    return re.sub(r"[^\w\- ]", "", title).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    result = set()
    in_fence = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            in_fence = not in_fence
            continue
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if in_fence or not m:
            continue
        base = heading_anchor(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        result.add(base if n == 0 else f"{base}-{n}")
    return result


def test_heading_anchor_follows_github() -> None:
    assert heading_anchor("Frames and model (Eqs. 1–7)") == "frames-and-model-eqs-17"
    assert heading_anchor("Exit status and `--json`") == "exit-status-and---json"
    assert heading_anchor("The paper's simulations (Section 5)") == (
        "the-papers-simulations-section-5"
    )


def test_every_relative_link_in_the_docs_resolves() -> None:
    broken = []
    checked = 0
    for doc in DOC_FILES:
        for lineno, line in _prose_lines(doc.read_text(encoding="utf-8")):
            for target in LINK.findall(line):
                if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                    continue  # https:, mailto: ...
                checked += 1
                where = f"{doc.relative_to(REPO)}:{lineno}: ({target})"
                file_part, _, anchor = target.partition("#")
                dest = (doc.parent / file_part).resolve() if file_part else doc
                if not dest.exists():
                    broken.append(f"{where}: no such file")
                elif REPO not in dest.parents and dest != REPO:
                    broken.append(f"{where}: outside the repository")
                elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                    broken.append(f"{where}: no heading #{anchor} in {dest.relative_to(REPO)}")
    assert checked > 10, "found too few links: is the link pattern right?"
    assert not broken, "broken links:\n" + "\n".join(broken)


# -- docs/reference/cli.md against --help -------------------------------------------------

ZENOH_OPTIONS = {"--swarm", "--zenoh-connect", "--zenoh-listen", "--zenoh-mode", "--zenoh-config"}
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _help(words: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        main([*words, "--help"])
    assert exc.value.code == 0
    return out.getvalue()


def _help_facts(text: str) -> tuple[set[str], set[str], set[str], set[int]]:
    """(options, positionals, sub-commands, exit statuses) that a ``--help`` text lists."""
    usage = text.split("\n\n", 1)[0]
    options = set(OPTION.findall(usage)) - {"--help"}
    positionals: set[str] = set()
    subcommands: set[str] = set()
    section = re.search(r"^positional arguments:\n((?:  .*\n)+)", text, re.M)
    for line in section.group(1).splitlines() if section else []:
        if m := re.match(r"^  ([A-Z][A-Z_]*)(\s|$)", line):
            positionals.add(m.group(1))
        elif m := re.match(r"^    ([a-z][a-z-]*)(\s|$)", line):
            subcommands.add(m.group(1))
    if subcommands:  # the sub-command's metavar (ACTION, TOOL) is not an argument
        positionals -= {w for w in positionals if re.search(rf"\b{w} \.\.\.", usage)}
    epilog = text.split("exit status:\n", 1)[1] if "exit status:\n" in text else ""
    statuses = {int(m) for m in re.findall(r"^  (\d+)  ", epilog, re.M)}
    return options, positionals, subcommands, statuses


def _page_sections() -> dict[str, str]:
    """``run`` / ``ground formation`` ... → the text of its section of the CLI page."""
    sections: dict[str, str] = {}
    current = None
    for line in CLI_PAGE.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^#{2,3} ", line)
        if m:
            title = re.match(r"^#{2,3} `uavlink ([a-z][a-z ]*)`$", line)
            current = title.group(1) if title else None
            if current is not None:
                assert current not in sections, f"two sections for uavlink {current}"
                sections[current] = ""
            continue
        if current is not None:
            sections[current] += line + "\n"
    return sections


def _page_facts(section: str) -> tuple[set[str], set[str], set[str], set[int], set[str]]:
    """(options, positionals, sub-commands, exit statuses, every option the text names)."""
    options: set[str] = set()
    positionals: set[str] = set()
    subcommands: set[str] = set()
    for line in section.splitlines():
        if not line.startswith("| ") or line.startswith(("| ---", "| option")):
            continue
        first = line.split(" | ", 1)[0].removeprefix("| ")
        if first.strip() == "Zenoh options":
            options |= ZENOH_OPTIONS
        options |= set(OPTION.findall(first))
        for word in re.findall(r"`([^`]*)`", first):
            if re.fullmatch(r"[A-Z][A-Z_]*", word):
                positionals.add(word)
            elif re.fullmatch(r"[a-z][a-z-]*", word):
                subcommands.add(word)
    status_line = re.search(r"^Exit status[^:]*:(.*?)(?:\n\n|\Z)", section, re.M | re.S)
    statuses = (
        {int(s) for s in re.findall(r"`(\d+)`", status_line.group(1))} if status_line else set()
    )
    return options, positionals, subcommands, statuses, set(OPTION.findall(section))


def test_cli_reference_names_every_command_and_nothing_else() -> None:
    sections = _page_sections()
    expected = set(COMMANDS)
    for name in COMMANDS:
        expected |= {f"{name} {sub}" for sub in _help_facts(_help([name]))[2]}
    assert set(sections) == expected


@pytest.mark.parametrize(
    "command", [*COMMANDS, "ground formation", "log info", "log cat", "log export"]
)
def test_cli_reference_agrees_with_help(command: str) -> None:
    section = _page_sections()[command]
    help_text = _help(command.split())
    options, positionals, subcommands, statuses = _help_facts(help_text)
    page_options, page_positionals, page_subcommands, page_statuses, named = _page_facts(section)
    assert page_options == options, f"options of uavlink {command}: page vs --help"
    assert page_positionals == positionals, f"arguments of uavlink {command}: page vs --help"
    assert page_subcommands == subcommands, f"sub-commands of uavlink {command}: page vs --help"
    assert page_statuses == statuses, f"exit statuses of uavlink {command}: page vs --help"
    assert named <= options | {"--help"}, f"the section names options uavlink {command} lacks"


def test_cli_help_parsing_sees_what_is_there() -> None:
    """The --help reader itself: an option, an argument, a sub-command and the statuses."""
    options, positionals, subcommands, statuses = _help_facts(_help(["ground"]))
    assert {"--scenario", "--gcs-listen", "--swarm"} <= options
    assert subcommands == {"formation"} and not positionals
    assert statuses == {0, 1, 2}
    options, positionals, _, _ = _help_facts(_help(["report"]))
    assert options == {"--json", "--plots", "--quiet"} and positionals == {"LOG"}


# -- docs/reference/report-json.md against the report -------------------------------------


def _documented_report() -> dict[str, object]:
    text = REPORT_PAGE.read_text(encoding="utf-8")
    blocks = re.findall(r"^```json\n(.*?)^```", text, re.M | re.S)
    assert len(blocks) == 1, "the page should show one JSON example"
    doc: dict[str, object] = json.loads(blocks[0])
    return doc


def test_report_json_reference_has_exactly_the_report_keys() -> None:
    t = np.array([0.0, 1.0])
    p = np.array([[[0.0, 0.0, 3000.0], [0.0, 100.0, 3000.0]]] * 2)
    v = np.full((2, 2, 3), [160.0, 0.0, 0.0])
    line = FormationCommand(
        id=1, name="line", t_start=0.0,
        offsets={"1": [0.0, 0.0, 0.0], "2": [0.0, 100.0, 0.0]},
        offsets_frame={"1": [0.0, 0.0, 0.0], "2": [0.0, 100.0, 0.0]},
        p0=[0.0, 0.0, 3000.0], v0=[160.0, 0.0, 0.0],
    )  # fmt: skip
    run = RunData(
        metadata={"scenario": "s", "engine": "batch", "seed": "1"},
        ids=[1, 2], t=t, p=p, v=v, formations=[line],
        obstacles=[(np.array([5000.0, 0.0, 3000.0]), 100.0)],
    )  # fmt: skip
    report = compute_report(run)
    doc = _documented_report()
    assert set(doc) == set(report)
    final_doc, final = doc["final"], report["final"]
    assert isinstance(final_doc, dict) and set(final_doc) == set(final)
    reconf_doc = doc["reconfigurations"]
    assert isinstance(reconf_doc, list)
    assert all(set(item) == set(report["reconfigurations"][0]) for item in reconf_doc)
    # and the table below the example explains every key
    table = REPORT_PAGE.read_text(encoding="utf-8").split("```", 2)[2]
    first_cells = re.findall(r"^\| (`[^|]*`) \|", table, re.M)  # "`scenario`, `engine`"
    explained = {key for cell in first_cells for key in re.findall(r"`([^`]+)`", cell)}
    keys = set(report) - {"final"} | {f"final.{k}" for k in final}
    assert keys <= explained, f"keys without a line in the table: {sorted(keys - explained)}"


# -- docs/reference/zenoh-keys.md against uavlink.bus.channels and uavlink.bus.messages ---------------


def test_zenoh_reference_lists_every_key_kind_and_every_payload_field() -> None:
    text = (REPO / "docs" / "reference" / "zenoh-keys.md").read_text(encoding="utf-8")
    first_cells = re.findall(r"^\| (`[^|]+)\|", text, re.M)  # (a cell may name several keys)
    keys = (key for cell in first_cells for key in re.findall(r"`([^`]+)`", cell))
    documented_keys = {key.removeprefix("vehicle/<id>/") for key in keys}
    recorded = {c.name for c in CHANNELS if not c.derived and not c.name.endswith("/*")}
    assert recorded | {"lockstep/<role>/<id>"} <= documented_keys
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \| (.*) \|$", text, re.M)}
    for payload_type in (*PAYLOAD_TYPES, LinkSample):
        name = payload_type.__name__
        assert name in rows, f"no row for payload type {name}"
        named = set(re.findall(r"`(\w+)`", rows[name]))
        missing = {f.name for f in msgspec.structs.fields(payload_type)} - named
        assert not missing, f"{name}: fields not documented: {sorted(missing)}"
