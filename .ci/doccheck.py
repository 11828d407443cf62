#!/usr/bin/env python3
"""The docs check: the README and every page of the book (docs/SUMMARY.md).

1. Links: every relative link names a file that exists, and its #anchor a heading of that
   page (GitHub's and mdBook's ids: lower case, punctuation dropped, spaces to hyphens).
2. Commands: every `quadstack ...`, `./target/release/quadstack ...`, `cargo run --release
   -- ...` and `gcs ...` line of a shell block is parsed by the binary it names, with
   QUADSTACK_PARSE_ONLY set (parsed, nothing run). A synopsis's [optional] parts are left
   out, `$VAR`s replaced by a word.
3. Generated pages are what the binaries say now: the command reference
   (docs/reference/cli.md, every `--help`) and the results (docs/research/results-generated.md,
   `quadstack compare`'s tables and findings, stamped with commit, date and machine; the stamp
   is not compared), and the gain margins (docs/gains-generated.md, `quadstack gains check` and
   `gains sweep`) and the configuration keys (docs/reference/config.md, `quadstack config
   reference`). `.ci/doccheck.py --write-reference` writes them; a stale one fails,
   naming its first stale line.
Every failure names the file and line.
Usage: .ci/doccheck.py [--write-reference] [BIN_DIR] (default target/release)
"""
import os
import re
import shlex
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WRITE = "--write-reference" in sys.argv
ARGS = [a for a in sys.argv[1:] if a != "--write-reference"]
BIN = os.path.abspath(ARGS[0]) if ARGS else os.path.join(ROOT, "target", "release")
REFERENCE = "docs/reference/cli.md"
RESULTS = "docs/research/results-generated.md"
MARGINS = "docs/gains-generated.md"
CONFIG = "docs/reference/config.md"
STAMP = "<!-- stamp -->"


def stamp():
    def out(cmd):
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        return r.stdout.strip() if r.returncode == 0 else "?"
    commit = out(["git", "rev-parse", "--short", "HEAD"])
    if out(["git", "status", "--porcelain", "--untracked-files=no"]) not in ("", "?"):
        commit += " with uncommitted changes"
    cpu = "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    date = out(["date", "-u", "+%Y-%m-%d %H:%M UTC"])
    return f"{STAMP} Generated at commit {commit}, {date}, on {os.uname().machine} ({cpu}, {os.cpu_count()} CPUs)."


def results():
    r = subprocess.run([os.path.join(BIN, "quadstack"), "compare"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"quadstack compare: exit {r.returncode}: {r.stderr.strip()}")
    lines = r.stdout.rstrip().split("\n")
    # The first line carries the wall time; the last the PX4 row's hint.
    body = [l for l in lines[1:] if not l.startswith("(the PX4 row is skipped")]
    return "\n".join([
        "# Results, generated\n",
        "`quadstack compare` on the built-in plant (Iris, mass_estimate_ratio 0.9): the thesis's",
        "tables with its own figures beside ours, and its findings checked on this matrix. Written",
        "by `python3 .ci/doccheck.py --write-reference`; CI runs compare again and fails when a",
        "figure here differs. What the figures mean: [Results, beside the thesis's](results.md).\n",
        stamp() + "\n",
        "```text",
        "\n".join(body).rstrip(),
        "```\n",
    ])


def run(args, timeout=300):
    r = subprocess.run([os.path.join(BIN, "quadstack")] + args, cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    if r.returncode != 0:
        raise SystemExit(f"quadstack {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")
    return r.stdout.rstrip()


def margins():
    return "\n".join([
        "# Gain margins, generated\n",
        "The rule book's margins of the shipped gains and the sweep of the model against flight,",
        "as the binaries print them now. Written by `python3 .ci/doccheck.py --write-reference`;",
        "CI runs the commands again and fails when a figure here differs. What they mean:",
        "[Gains you can fly](gains.md).\n",
        stamp() + "\n",
        "## `quadstack gains check` (Iris, x500)\n",
        run(["gains", "check"]) + "\n",
        run(["gains", "check", "--vehicle", "x500"]) + "\n",
        "## `quadstack gains sweep` (Iris, x500)\n",
        run(["gains", "sweep"]) + "\n",
        "## `quadstack gains sweep --vehicles thesis`\n",
        run(["gains", "sweep", "--vehicles", "thesis"]) + "\n",
    ])


def unstamped(text):
    return "\n".join(l for l in text.split("\n") if not l.startswith(STAMP))


def help_of(exe, path):
    r = subprocess.run([os.path.join(BIN, exe)] + path + ["--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=30)
    if r.returncode != 0:
        raise SystemExit(f"{exe} {' '.join(path)} --help: exit {r.returncode}: {r.stderr.strip()}")
    return r.stdout.rstrip() + "\n"


def subcommands(text):
    out, inside = [], False
    for line in text.split("\n"):
        if line.startswith("Commands:"):
            inside = True
            continue
        if inside:
            m = re.match(r"^  (\S+)", line)
            if not m:
                break
            if m.group(1) != "help":
                out.append(m.group(1))
    return out


def reference():
    parts = [
        "# Command reference\n",
        "Every command and option, as the binaries' `--help` prints it. Generated — edit the doc",
        "comments in `src/main.rs` and `services/ground_link/src/bin/gcs.rs`, then run",
        "`python3 .ci/doccheck.py --write-reference`; CI fails when this page is stale.\n",
    ]

    def walk(exe, shown, path):
        text = help_of(exe, path)
        parts.append(f"## `{' '.join(shown + path)}`\n")
        parts.append("```text\n" + text + "```\n")
        for sub in subcommands(text):
            walk(exe, shown, path + [sub])

    top = help_of("quadstack", [])
    parts.append("## `quadstack`\n")
    parts.append("```text\n" + top + "```\n")
    for sub in subcommands(top):
        if sub == "gcs":
            walk("gcs", ["quadstack", "gcs"], [])
        else:
            walk("quadstack", ["quadstack"], [sub])
    return "\n".join(parts)


def check_generated(errors):
    config = lambda: run(["config", "reference"]) + "\n"
    for path_rel, make in ((REFERENCE, reference), (RESULTS, results), (MARGINS, margins),
                           (CONFIG, config)):
        want = make()
        path = os.path.join(ROOT, path_rel)
        if WRITE:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            open(path, "w", encoding="utf-8").write(want)
            continue
        have = open(path, encoding="utf-8").read() if os.path.exists(path) else ""
        if unstamped(have) != unstamped(want):
            a, b = have.split("\n"), want.split("\n")
            n = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y and not x.startswith(STAMP)),
                     min(len(a), len(b)))
            errors.append(f"{path_rel}:{n + 1}: stale (the binaries say otherwise now): "
                          f"run python3 .ci/doccheck.py --write-reference")


def pages():
    out = ["README.md", "docs/SUMMARY.md"]
    for m in re.finditer(r"\]\(([^)]+\.md)\)", open(os.path.join(ROOT, "docs/SUMMARY.md")).read()):
        out.append(os.path.normpath(os.path.join("docs", m.group(1))))
    return out


def slug(heading):
    h = re.sub(r"`|\*\*|\*|_(?=\W)|\[|\]\([^)]*\)", "", heading).strip().lower()
    h = re.sub(r"[^\w\- ]", "", h, flags=re.UNICODE)
    return h.replace(" ", "-")


def anchors(path):
    ids, seen, fence = set(), {}, False
    for line in open(path, encoding="utf-8"):
        if line.startswith("```"):
            fence = not fence
        m = None if fence else re.match(r"^#{1,6} (.*)", line)
        if m:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            ids.add(s if n == 0 else f"{s}-{n}")
            seen[s] = n + 1
    return ids


def check_links(page, lines, errors):
    fence = False
    for i, line in enumerate(lines, 1):
        if line.startswith("```"):
            fence = not fence
        if fence:
            continue
        for m in re.finditer(r"\]\(([^)\s]+)\)", re.sub(r"`[^`]*`", "", line)):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            full = os.path.normpath(os.path.join(ROOT, os.path.dirname(page), path)) if path else os.path.join(ROOT, page)
            if not os.path.exists(full):
                errors.append(f"{page}:{i}: dead link `{target}`: {os.path.relpath(full, ROOT)} does not exist")
            elif anchor and full.endswith(".md") and anchor not in anchors(full):
                errors.append(f"{page}:{i}: dead link `{target}`: no heading `#{anchor}` in {os.path.relpath(full, ROOT)}")


ENV = r"(?:[A-Z_][A-Z0-9_]*=\S*\s+)*"   # leading NAME=value assignments
COMMAND = re.compile(r"^(?:\$ )?" + ENV + r"(?:(?:\./target/release/)?(quadstack|gcs)\s|cargo run --release -- )")


def commands(lines):
    """(line number, argv) of each command line of the shell blocks."""
    fence, lang, i = False, "", 0
    while i < len(lines):
        line = lines[i]
        i += 1
        if line.startswith("```"):
            fence, lang = (not fence), line[3:].strip()
            continue
        if not fence or lang not in ("", "sh", "bash", "shell", "console"):
            continue
        start = i
        text = line.strip()
        while text.endswith("\\") and i < len(lines):
            text = text[:-1] + " " + lines[i].strip()
            i += 1
        if not COMMAND.match(text):
            continue
        text = re.sub(r"^\$ ", "", text)
        text = re.sub("^" + ENV, "", text)
        text = re.sub(r"\s#.*$", "", text)            # a comment
        text = re.sub(r"\s*&\s*$", "", text)          # backgrounded
        text = re.sub(r"\[[^\]]*\]", "", text)         # a synopsis's optional parts
        text = re.sub(r"\$\{?[A-Za-z_][A-Za-z0-9_]*\}?", "1", text)
        argv = shlex.split(text)
        # A redirection or a pipe ends the command (shlex keeps quoted ones as words).
        for k, w in enumerate(argv):
            if w in (">", ">>", "|", "2>", "&&", ";") or w.startswith(">"):
                argv = argv[:k]
                break
        if argv[:3] == ["cargo", "run", "--release"]:
            argv = ["quadstack"] + argv[4:]
        argv[0] = os.path.basename(argv[0])
        yield start, argv


def main():
    errors, parsed = [], 0
    check_generated(errors)
    for page in pages():
        lines = open(os.path.join(ROOT, page), encoding="utf-8").read().split("\n")
        check_links(page, lines, errors)
        for n, argv in commands(lines):
            exe = os.path.join(BIN, argv[0])
            r = subprocess.run([exe] + argv[1:], cwd=ROOT, capture_output=True, text=True,
                               env=dict(os.environ, QUADSTACK_PARSE_ONLY="1"), timeout=30)
            parsed += 1
            if r.returncode != 0:
                why = (r.stderr.strip().split("\n") or ["?"])[0]
                errors.append(f"{page}:{n}: `{' '.join(argv)}` does not parse: {why}")
    for e in errors:
        print(e)
    print(f"doccheck: {len(pages())} pages, {parsed} commands parsed, {len(errors)} problems")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
