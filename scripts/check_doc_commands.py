#!/usr/bin/env python3
r"""
Run every shell command of README.md and doc/*.md as written, in a temporary copy.

Run from anywhere (it takes minutes: the commands plan, compile and start nodes)::

    .venv/bin/python scripts/check_doc_commands.py [--slow] [--suite] [--fresh] [FILE ...]

Which commands are run (the rules; `extract_blocks` and `classify` implement them):

* Only fenced blocks whose info string is ``bash``, ``sh`` or ``shell``. Usage synopses and
  program output go in blocks without a language or marked ``text``/``console``, which are
  never run. Each line is one command (a trailing ``\\`` continues it); comment lines are
  dropped. All commands of one block run in one ``bash`` process, in order, so a variable
  set in a block (``BAG=$(ls -d recordings/... | tail -n 1)``) holds for the rest of it.
* A command whose program needs a ROS 2 install outside the venv (``ros2``, ``colcon``,
  ``rosdep``, ``source``) is not run: the venv has the ROS 2 Python wheels but no ``ros2``
  CLI. The fast test (``test/test_doc_commands.py``) still checks its names.
* A command that runs the whole test suite (``pytest`` without a test path) runs only with
  ``--suite`` (CI runs it through ``.ci/run``).
* An HTML comment on the line before a block changes how the block is run:
  ``<!-- doc-check: slow -->`` (a long benchmark: run only with ``--slow``),
  ``<!-- doc-check: background -->`` (a program that runs until Ctrl-C, such as the node:
  it must either still run after ``--settle`` seconds, and then exit 0 or 130 on SIGINT,
  or have ended with 0), ``<!-- doc-check: skip -->`` (never run).
* A command must exit 0, unless its trailing comment says ``# exits N``.

Where they run: the files git tracks are copied to a temporary directory, the blocks of
README.md first and then of ``doc/*.md`` in name order, so the README's main job leaves the
recording that later pages replay. The venv is the checkout's ``.venv``, linked into the
copy; with ``--fresh`` it is not linked, and the README's first command builds a new one.
DDS stays on loopback: every command gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
the checker's ``ROS_DOMAIN_ID`` (``--domain-id``, default a random one from 1 to 101); a
``ROS_DOMAIN_ID=N`` written in a command is replaced by it, so that parallel checks do not
cross-talk. Prints one line per command and a summary; exit code 1 if any failed.
"""

import argparse
import ast
from dataclasses import dataclass
import os
import random
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
SHELLS = ('bash', 'sh', 'shell')
ROS_INSTALL_PROGRAMS = ('ros2', 'colcon', 'rosdep', 'source')
MARKER = re.compile(r'^<!--\s*doc-check:\s*(slow|background|skip)\b.*-->\s*$')
EXPECTED_EXIT = re.compile(r'#.*\bexits\s+(\d+)')
DOMAIN_ASSIGNMENT = re.compile(r'\bROS_DOMAIN_ID=\d+')
FAILED = 97         # the exit code of a block script whose command exited otherwise


@dataclass
class Block:
    """One fenced code block: where it is, its language, its marker and its commands."""

    path: str           # relative to the repository root
    line: int           # 1-based line of the opening fence
    lang: str
    marker: str         # '', 'slow', 'background' or 'skip'
    commands: list      # of (line, command text with its trailing comment)


def doc_files(root=ROOT):
    """Return README.md and doc/*.md, relative to `root`, in the order they are run."""
    doc = os.path.join(root, 'doc')
    pages = sorted(f for f in os.listdir(doc) if f.endswith('.md')) if os.path.isdir(doc) else []
    return ['README.md'] + [os.path.join('doc', f) for f in pages]


def extract_blocks(text, path='<doc>'):
    """
    Return the fenced blocks of markdown `text`, each with its commands.

    Parameters
    ----------
    text : str
        Markdown.
    path : str
        Name for the report.

    Returns
    -------
    list of Block

    """
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        fence = re.match(r'^(\s*)(`{3,})\s*([\w-]*)', lines[i])
        if not fence:
            i += 1
            continue
        indent, ticks, lang = fence.group(1), fence.group(2), fence.group(3).lower()
        previous = next((lines[k].strip() for k in range(i - 1, -1, -1) if lines[k].strip()),
                        '')
        marker = MARKER.match(previous)
        body, start, i = [], i + 1, i + 1
        while i < len(lines) and not lines[i].strip().startswith(ticks):
            body.append((i + 1, lines[i][len(indent):] if lines[i].startswith(indent)
                         else lines[i]))
            i += 1
        i += 1
        blocks.append(Block(path, start, lang, marker.group(1) if marker else '',
                            _commands(body) if lang in SHELLS else []))
    return blocks


def _commands(body):
    """Join continued lines and drop comment lines: [(line, command)]."""
    out, pending, first = [], '', None
    for number, line in body:
        stripped = line.strip()
        if not pending and (not stripped or stripped.startswith('#')):
            continue
        if first is None:
            first = number
        if stripped.endswith('\\'):
            pending += stripped[:-1].rstrip() + ' '
            continue
        out.append((first, pending + stripped))
        pending, first = '', None
    if pending:
        out.append((first, pending.strip()))
    return out


def words(command):
    """Return the shell words of `command` (comments dropped), or None if unparsable."""
    try:
        return shlex.split(command, comments=True)
    except ValueError:
        return None


def simple_commands(command):
    """Split `command` at ``&&``, ``||``, ``;`` and ``|``: a list of word lists."""
    parts, current = [], []
    for word in words(command) or []:
        if word in ('&&', '||', ';', '|'):
            parts.append(current)
            current = []
        elif word.startswith('>') or word.startswith('2>'):
            current.append('>')
        else:
            current.append(word)
    parts.append(current)
    out = []
    for part in parts:
        if '>' in part:
            part = part[:part.index('>')]
        while part and re.match(r'^[A-Za-z_][A-Za-z0-9_]*=', part[0]):
            part = part[1:]      # environment assignments before the program
        if part:
            out.append(part)
    return out


def program(word):
    """Return the program name of a command word (``.venv/bin/cable-balance-plan``: its name)."""
    return os.path.basename(word)


def classify(command):
    """
    Return (reason not to run it or '', expected exit code) of one command, by the rules.

    The block's marker is applied by the caller.
    """
    expected = EXPECTED_EXIT.search(command)
    code = int(expected.group(1)) if expected else 0
    for argv in simple_commands(command):
        name = program(argv[0])
        if name in ROS_INSTALL_PROGRAMS:
            return f'needs a ROS 2 install ({name})', code
        tests = argv[argv.index('pytest') + 1:] if 'pytest' in argv else None
        if tests is not None and not any(not a.startswith('-') and ('/' in a or a.endswith('.py'))
                                         for a in tests):
            return 'the whole test suite (--suite runs it)', code
    return '', code


def block_script(commands, background):
    """
    Return the bash script of one block: each command, then a check of its exit code.

    A failing command ends the script with `FAILED` after naming itself on stderr
    (``doc-check: exit RC at command K: COMMAND``, K from 0); in a background block the last
    command may also end with 130 (Ctrl-C).
    """
    lines = []
    for k, (_, command, code) in enumerate(commands):
        allowed = [code] + ([130] if background and k == len(commands) - 1 else [])
        test = ' && '.join(f'[ "$rc" -ne {c} ]' for c in allowed)
        report = f'echo "doc-check: exit $rc at command {k}: "{shlex.quote(command)} >&2'
        lines += [command, 'rc=$?', f'if {test}; then {report}; exit {FAILED}; fi']
    return '\n'.join(lines) + '\n'


def copy_repository(root, target):
    """Copy the files git tracks (and untracked, not ignored ones) of `root` to `target`."""
    files = subprocess.run(['git', '-C', root, 'ls-files', '-co', '--exclude-standard', '-z'],
                           capture_output=True, check=True).stdout.decode().split('\0')
    for name in filter(None, files):
        source = os.path.join(root, name)
        if not os.path.isfile(source):
            continue
        dest = os.path.join(target, name)
        os.makedirs(os.path.dirname(dest), exist_ok=True)
        with open(source, 'rb') as src, open(dest, 'wb') as out:
            out.write(src.read())
        os.chmod(dest, os.stat(source).st_mode)


def run_block(block, commands, cwd, env, timeout, settle):
    """
    Run the commands of one block.

    Returns
    -------
    failed : int or None
        Index of the command that failed (0 when it is not known, e.g. after a timeout),
        None if all succeeded.
    seconds : float
    tail : str
        The last lines of the block's output when it failed.

    """
    background = block.marker == 'background'
    script = block_script(commands, background)
    t0 = time.monotonic()
    with tempfile.TemporaryFile('w+') as log:
        proc = subprocess.Popen(['bash', '-c', script], cwd=cwd, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        try:
            if background:
                try:
                    code = proc.wait(timeout=settle)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGINT)      # the group of the bash we started
                    code = proc.wait(timeout=60)
            else:
                code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            code = f'timeout after {timeout:g} s'
        log.seek(0)
        output = log.read()
    tail = '\n'.join(output.strip().splitlines()[-8:])
    if code == 0:
        return None, time.monotonic() - t0, ''
    where = re.search(r'doc-check: exit \d+ at command (\d+)', output)
    return int(where.group(1)) if where else 0, time.monotonic() - t0, tail


# --- static checks (test/test_doc_commands.py): names, options, files, links ------------

PATH_ARGUMENT = re.compile(r'^(config|scripts|benchmarks|test|doc)/[^*$?]*$')
OPTION = re.compile(r'^--?[A-Za-z][\w-]*')


def console_scripts(root=ROOT):
    """Return {console script: ros2 run name} from setup.py's EXECUTABLES."""
    with open(os.path.join(root, 'setup.py')) as stream:
        tree = ast.parse(stream.read())
    for node in ast.walk(tree):
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and getattr(node.targets[0], 'id', None) == 'EXECUTABLES'):
            return {name: exe for name, (exe, _) in ast.literal_eval(node.value).items()}
    raise ValueError('setup.py defines no EXECUTABLES')


def help_options(text):
    """Return the options (``--name``, ``-n``) a ``--help`` text names."""
    return set(re.findall(r'(?<![\w-])(--?[A-Za-z][\w-]*)', text))


def node_parameters(text):
    """Return the parameter names listed in the node's ``--help`` text."""
    rows = text.split('parameters (name, default):', 1)[-1].splitlines()
    return {row.split()[0] for row in rows if row.startswith('  ') and row.split()}


def script_options(path):
    """Return the options a Python script's argparse parser declares (and -h, --help)."""
    with open(path) as stream:
        source = stream.read()
    return set(re.findall(r"add_argument\(\s*'(--?[\w-]+)'", source)) | {'-h', '--help'}


def _option_problems(name, args, helps, root):
    """Problems of the options of console script `name` given `args`."""
    out, ros = [], False
    node = name == 'cable-balance-planner'
    for k, arg in enumerate(args):
        if arg == '--ros-args':
            ros = True
        elif ros and arg == '-p' and k + 1 < len(args) and node:
            param = args[k + 1].split(':=')[0]
            if param not in node_parameters(helps[name]):
                out.append(f'{name}: unknown parameter {param}')
        elif ros and arg == '--params-file' and k + 1 < len(args):
            if not os.path.exists(os.path.join(root, args[k + 1])):
                out.append(f'{name}: no such file {args[k + 1]}')
        elif not ros and OPTION.match(arg):
            option = arg.split('=')[0]
            if option not in help_options(helps[name]):
                out.append(f'{name}: its --help names no option {option}')
    return out


def command_problems(command, helps, root=ROOT):
    """
    Return what is wrong with the names in one documented command.

    Parameters
    ----------
    command : str
        One shell command of a block (or an inline code span).
    helps : dict
        {console script: its ``--help`` text}, every console script of setup.py.
    root : str
        The repository the files are looked up in.

    Returns
    -------
    list of str

    """
    out = []
    ros2_names = {exe: name for name, exe in console_scripts(root).items()}
    for argv in simple_commands(command):
        name, args = program(argv[0]), argv[1:]
        if name == 'ros2' and args[:2] == ['run', 'cable_balance_planner']:
            exe = args[2] if len(args) > 2 else ''
            if exe not in ros2_names:
                out.append(f'ros2 run: no executable {exe!r} (setup.py: '
                           f'{", ".join(sorted(ros2_names))})')
            else:
                out += _option_problems(ros2_names[exe], args[3:], helps, root)
        elif name == 'ros2' and args[:1] == ['topic'] and len(args) > 2:
            topic = args[2]
            known = set(re.findall(r'~/(\w+)', helps['cable-balance-planner']))
            if (topic.startswith('/cable_balance_planner/')
                    and topic.rsplit('/', 1)[1] not in known):
                out.append(f'ros2 topic: the node has no topic {topic}')
        elif name in helps:
            out += _option_problems(name, args, helps, root)
        elif name.startswith('cable-balance'):
            out.append(f'no console script {name} (setup.py: {", ".join(sorted(helps))})')
        elif re.match(r'^python(3(\.\d+)?)?$', name) and args:
            if args[0].endswith('.py'):
                path = os.path.join(root, args[0])
                if not os.path.exists(path):
                    out.append(f'python: no such file {args[0]}')
                else:
                    known = script_options(path)
                    out += [f'{args[0]}: declares no option {a.split("=")[0]}' for a in args[1:]
                            if OPTION.match(a) and a.split('=')[0] not in known]
        for arg in args:
            path = arg.split('::')[0]      # pytest's node ids
            if PATH_ARGUMENT.match(path) and not os.path.exists(os.path.join(root, path)):
                out.append(f'{name}: no such file {path}')
    return list(dict.fromkeys(out))


def _slug(heading):
    """Return the GitHub anchor of a markdown heading."""
    return re.sub(r'[^\w\- ]', '', heading.strip().lower()).replace(' ', '-')


def link_problems(path, text, root=ROOT):
    """Return the broken relative links of markdown `text` (at `path`) and those leaving root."""
    out = []
    for target in re.findall(r'\]\(([^)\s]+)\)', text):
        if re.match(r'^[a-z]+:', target):
            continue
        file, _, anchor = target.partition('#')
        resolved = (os.path.join(root, path) if not file else
                    os.path.normpath(os.path.join(root, os.path.dirname(path), file)))
        if os.path.relpath(resolved, root).startswith('..'):
            out.append(f'{path}: link {target} points outside the repository')
        elif not os.path.exists(resolved):
            out.append(f'{path}: link {target}: no such file')
        elif anchor and resolved.endswith('.md'):
            with open(resolved) as stream:
                headings = re.findall(r'^#+\s+(.*)$', stream.read(), re.M)
            if anchor not in {_slug(h) for h in headings}:
                out.append(f'{path}: link {target}: no such heading')
    return out


def readme_problems(root=ROOT):
    """Check the README's length and two commands (the test command is .ci/run's)."""
    with open(os.path.join(root, 'README.md')) as stream:
        readme = stream.read()
    out = []
    if len(readme.splitlines()) > 300:
        out.append(f'README.md has {len(readme.splitlines())} lines (at most 300)')
    shell = [b for b in extract_blocks(readme, 'README.md') if b.commands]
    if len(shell) < 2:
        return out + ['README.md: the two commands are missing']
    main_job, suite = shell[0].commands[0][1], shell[1].commands[0][1]
    if 'scripts/demo_path1.py' not in main_job:
        out.append(f'README.md: the first command does not run scripts/demo_path1.py: {main_job}')
    with open(os.path.join(root, '.ci', 'run')) as stream:
        ci = [line.strip() for line in stream if line.strip() and not line.startswith('#')]
    if suite not in ci:
        out.append(f'README.md: its test command is not the one .ci/run runs: {suite}')
    return out


def static_problems(helps, root=ROOT, files=None):
    """Return every problem of the static checks over README.md and doc/*.md."""
    out = readme_problems(root) if files is None else []
    for path in files or doc_files(root):
        with open(os.path.join(root, path)) as stream:
            text = stream.read()
        out += link_problems(path, text, root)
        for block in extract_blocks(text, path):
            for line, command in block.commands:
                out += [f'{path}:{line}: {p}' for p in command_problems(command, helps, root)]
        for span in re.findall(r'(?<!`)`(cable-balance-[a-z-]+(?: [^`]*)?)`(?!`)', text):
            out += [f'{path}: `{span}`: {p}' for p in command_problems(span, helps, root)]
    return out


def main(argv=None):
    """Run the documentation's commands; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('files', nargs='*', help='markdown files (default: README.md, doc/*.md)')
    parser.add_argument('--slow', action='store_true', help='also run blocks marked slow')
    parser.add_argument('--suite', action='store_true', help='also run the whole test suite')
    parser.add_argument('--fresh', action='store_true',
                        help="do not link the checkout's .venv: the README's setup builds one")
    parser.add_argument('--timeout', type=float, default=900.0, help='s per block')
    parser.add_argument('--settle', type=float, default=30.0,
                        help='s a background block runs before it gets SIGINT')
    parser.add_argument('--domain-id', type=int,
                        default=random.SystemRandom().randint(1, 101))
    parser.add_argument('--list', action='store_true', help='list the commands, run nothing')
    args = parser.parse_args(argv)
    files = [os.path.relpath(os.path.abspath(f), ROOT) for f in args.files] or doc_files()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(args.domain_id))
    env.pop('VIRTUAL_ENV', None)
    failures, counts = [], {'ok': 0, 'failed': 0, 'not run': 0}
    with tempfile.TemporaryDirectory(prefix='doc-check-') as work:
        if not args.list:
            copy_repository(ROOT, work)
            venv = os.path.join(ROOT, '.venv')
            if not args.fresh and os.path.isdir(venv):
                os.symlink(venv, os.path.join(work, '.venv'))
            print(f'doc-check: in {work}, ROS_DOMAIN_ID={args.domain_id}', flush=True)
        for path in files:
            with open(os.path.join(ROOT, path)) as stream:
                blocks = extract_blocks(stream.read(), path)
            for block in blocks:
                run, skipped = [], []
                for line, command in block.commands:
                    reason, code = classify(command)
                    if block.marker == 'skip':
                        reason = 'marked skip'
                    elif block.marker == 'slow' and not args.slow and not reason:
                        reason = 'marked slow (--slow runs it)'
                    if reason == 'the whole test suite (--suite runs it)' and args.suite:
                        reason = ''
                    command = DOMAIN_ASSIGNMENT.sub(f'ROS_DOMAIN_ID={args.domain_id}', command)
                    (skipped if reason else run).append((line, command, code, reason))
                for line, command, _, reason in skipped:
                    counts['not run'] += 1
                    print(f'not run  {path}:{line}: {command}  [{reason}]', flush=True)
                if not run or args.list:
                    for line, command, _, _ in run:
                        print(f'would run {path}:{line}: {command}')
                    continue
                failed, seconds, tail = run_block(block, [r[:3] for r in run], work, env,
                                                  args.timeout, args.settle)
                for k, (line, command, _, _) in enumerate(run):
                    state = ('ok' if failed is None or k < failed else
                             'FAILED' if k == failed else 'not run')
                    counts['failed' if state == 'FAILED' else state] += 1
                    print(f'{state:8s} {path}:{line}: {command}'
                          + ('  [after a failure]' if state == 'not run' else ''), flush=True)
                print(f'         ({block.marker or "block"} of {len(run)} command(s), '
                      f'{seconds:.1f} s)', flush=True)
                if failed is not None:
                    failures.append(f'{path}:{block.line}')
                    print('         ' + tail.replace('\n', '\n         '), flush=True)
    summary = f'{counts["ok"]} ok, {counts["failed"]} failed, {counts["not run"]} not run'
    print(f'\ndoc-check: {summary}'
          + (f'; failed blocks: {", ".join(failures)}' if failures else ''))
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
