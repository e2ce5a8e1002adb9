"""mkdocs hooks: the parts of the site that are generated from the code, so that they cannot drift.

- ``<!-- cacto:help COMMAND -->`` becomes the command's usage, description and options, rendered from
  the Typer app's click command (a group, e.g. ``config``, gives each of its subcommands).
- ``<!-- cacto:commands -->`` becomes the table of every command with its one-line help and page.
- ``<!-- cacto:settings-table -->`` and ``<!-- cacto:task-table -->`` become the configuration tables
  of ``cacto config schema`` (generated from ``cacto_cli/settings.py`` and ``cacto_cli/task.py``).
- Every command without a hand-written ``commands/NAME.md`` gets a generated page, so a new command is
  documented by its own ``--help`` until someone writes more.

Links of the form ``(#anchor)`` in generated text (the settings' help sentences link to sections) are
resolved to the page that has a heading with that anchor.
"""

from __future__ import annotations

import html
import os
import re
from typing import Any

import typer
from markdown.extensions.toc import slugify

MARKER = re.compile(r"<!-- cacto:(?P<kind>help|commands|settings-table|task-table)(?: (?P<arg>[\w-]+))? -->")
HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
LOCAL_ANCHOR = re.compile(r"\]\(#([\w-]+)\)")

# anchor -> src_uri of the page whose heading makes it, filled by on_files
_ANCHORS: dict[str, str] = {}


def cli() -> Any:
    """The click command tree of ``cacto`` (the same object ``cacto --help`` renders)."""
    from cacto_cli.app import app

    return typer.main.get_command(app)


def command_names() -> list[str]:
    """The top-level command names, as ``cacto --help`` lists them."""
    return list(cli().commands)


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell: no HTML, no emphasis, no column break."""
    text = html.escape(" ".join(text.split()), quote=False)
    return re.sub(r"([|*_`\[\]])", r"\\\1", text)


def _paragraphs(text: str) -> str:
    """A click help text as Markdown paragraphs (``\\b`` blocks kept as written)."""
    blocks = []
    for block in re.split(r"\n\s*\n", text.strip()):
        if block.startswith("\b"):
            blocks.append("```text\n" + block[1:].strip("\n") + "\n```")
        else:
            blocks.append(_cell(block).replace("\\|", "|"))
    return "\n\n".join(blocks)


def render_command(name: str, heading_level: int = 3) -> str:
    """Usage, description and options of ``cacto NAME`` (each subcommand of a group)."""
    root = cli()
    command = root.commands.get(name)
    if command is None:
        raise KeyError(f"no command {name!r} in the cacto app (commands: {', '.join(root.commands)})")
    root_ctx = root.make_context("cacto", [name, "--help"], resilient_parsing=True)
    return _render(command, name, root_ctx, heading_level)


def _render(command: Any, name: str, parent: Any, level: int) -> str:
    ctx = command.make_context(name, [], parent=parent, resilient_parsing=True)
    out = ["```text", command.get_usage(ctx).strip(), "```", "", _paragraphs(command.help or "")]
    rows = []
    for param in command.params:
        record = param.get_help_record(ctx)
        if record is None:  # hidden
            continue
        names, help_text = record
        if param.param_type_name == "argument":
            shown = param.metavar or param.name.upper()  # as the usage line names it
            names = f"{shown} {names.split(' ', 1)[1] if ' ' in names else ''}".strip()
        rows.append(f"| `{names}` | {_cell(help_text)} |")
    rows.append("| `--help`, `-h` | Show the command's help and exit. |")
    out += ["", "| option | meaning |", "| --- | --- |", *rows]
    subcommands = getattr(command, "commands", None)
    if subcommands:
        for sub_name, sub in subcommands.items():
            title = f"`{ctx.command_path} {sub_name}`"
            out += ["", f"{'#' * level} {title}", "", _render(sub, sub_name, ctx, level + 1)]
    return "\n".join(out)


def render_command_list(page_uri: str) -> str:
    """The table of every command with its one-line help and a link to its page."""
    rows = ["| command | what it does |", "| --- | --- |"]
    for name, command in cli().commands.items():
        link = _relative(f"commands/{name}.md", page_uri)
        short = command.get_short_help_str(limit=200)
        rows.append(f"| [`cacto {name}`]({link}) | {_cell(short)} |")
    return "\n".join(rows)


def _relative(target_uri: str, page_uri: str) -> str:
    return os.path.relpath(target_uri, os.path.dirname(page_uri) or ".").replace(os.sep, "/")


def _resolve_anchors(text: str, page_uri: str) -> str:
    """``(#anchor)`` links of generated text, pointed at the page that has the heading."""

    def link(match: re.Match[str]) -> str:
        anchor = match.group(1)
        target = _ANCHORS.get(anchor)
        if target is None or target == page_uri:
            return match.group(0)
        return f"]({_relative(target, page_uri)}#{anchor})"

    return LOCAL_ANCHOR.sub(link, text)


def expand(markdown: str, page_uri: str) -> str:
    """Every generated block of a page's Markdown filled in."""

    def replace(match: re.Match[str]) -> str:
        kind, arg = match.group("kind"), match.group("arg")
        if kind == "help":
            if arg is None:
                raise ValueError(f"{page_uri}: <!-- cacto:help --> needs a command name")
            return render_command(arg)
        if kind == "commands":
            return render_command_list(page_uri)
        if kind == "settings-table":
            from cacto_cli.settings import markdown_table

            return _resolve_anchors(markdown_table(), page_uri)
        from cacto_cli.task import task_markdown_table

        return _resolve_anchors(task_markdown_table(), page_uri)

    return MARKER.sub(replace, markdown)


def headings(markdown: str) -> list[str]:
    """The headings of a Markdown text, outside fenced code."""
    return [match.group(1) for match in HEADING.finditer(FENCE.sub("", markdown))]


def generated_command_page(name: str) -> str:
    """The page of a command that has no hand-written one: its help, rendered."""
    return f"# `cacto {name}`\n\n<!-- cacto:help {name} -->\n"


def _commands_section(nav: list[Any]) -> list[Any]:
    """The list of the nav's ``Commands`` section (a detached list if there is none)."""
    for entry in nav:
        if isinstance(entry, dict) and isinstance(entry.get("Commands"), list):
            return entry["Commands"]
    return []


def _nav_uris(nav: Any) -> list[str]:
    """The page paths of a nav configuration, in order."""
    if isinstance(nav, str):
        return [nav]
    if isinstance(nav, dict):
        return [uri for value in nav.values() for uri in _nav_uris(value)]
    if isinstance(nav, list):
        return [uri for item in nav for uri in _nav_uris(item)]
    return []


# --- mkdocs events ---------------------------------------------------------------------------------


def on_files(files: Any, config: Any) -> Any:
    from mkdocs.structure.files import File

    commands_nav = _commands_section(config["nav"] or [])
    listed = {next(iter(entry.values())) if isinstance(entry, dict) else entry for entry in commands_nav}
    for name in command_names():
        uri = f"commands/{name}.md"
        if files.get_file_from_path(uri) is None:
            files.append(File.generated(config, uri, content=generated_command_page(name)))
        if uri not in listed:  # a new command joins the nav's Commands section by itself
            commands_nav.append({f"cacto {name}": uri})
    _ANCHORS.clear()
    # a heading found on several pages (Results and Performance repeat some) links to the first in the nav
    order = {uri: rank for rank, uri in enumerate(_nav_uris(config["nav"] or []))}
    pages = sorted(files.documentation_pages(), key=lambda file: order.get(file.src_uri, len(order)))
    for file in pages:
        for title in headings(file.content_string):
            _ANCHORS.setdefault(slugify(re.sub(r"[`*]", "", title), "-"), file.src_uri)
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    return expand(markdown, page.file.src_uri)
