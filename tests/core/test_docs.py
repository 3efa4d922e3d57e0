"""The documentation says what the code does: the fit-option table in docs/cli.md is the option
list of core/fitting/options.py (flags, Blender names, defaults), and the README's links lead
to files that exist."""
import re

from momo_prt.core.fitting.problem.options import CLI_NAMES, OPTION_SPECS


def _default_text(spec):
    if spec.type is bool:
        return ("auto (Blender: Auto)" if spec.default is None else "on" if spec.default else "off")
    text = "none" if spec.default is None else str(spec.default)
    return text + (" " + spec.unit if spec.unit else "") + (f" (Blender: {spec.none_value} = none)" if spec.optional else "")


def test_the_fit_option_table_is_the_option_list(repo):
    text = (repo / "docs" / "cli.md").read_text()
    rows = re.findall(r"^\| `(--[a-z-]+)`(?: / `--no-[a-z-]+`)? \| `([a-z_]+)` \| ([^|]+) \| ([^|]+) \|$", text, re.M)
    documented = {flag: (name, default.strip(), meaning.strip()) for flag, name, default, meaning in rows}
    want = {s.flag: (CLI_NAMES.get(s.name, s.name), _default_text(s), s.help) for s in OPTION_SPECS}
    assert documented == want


def test_the_readme_links_to_files_that_exist(repo):
    text = (repo / "README.md").read_text()
    links = re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text)
    assert "docs/cli.md" in links and "docs/images/fit.png" in links
    missing = [link for link in links if not (repo / link).exists()]
    assert not missing
    assert len(text.splitlines()) <= 250


def test_the_ibug_table_is_the_converters_mapping(repo):
    from momo_prt.core.convert.ibug68 import IBUG68_TO_BFM
    text = (repo / "docs" / "models.md").read_text()
    rows = {int(k): v for k, v in re.findall(r"^\| (\d+) \| `([a-z_.]+)` \|$", text, re.M)}
    assert rows == IBUG68_TO_BFM
