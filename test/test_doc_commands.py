"""
The documentation's commands name what exists: console scripts, their options, files, links.

Fast and static: every shell command in README.md and doc/*.md (the ``ros2 ...`` ones too)
is split into programs and arguments by `scripts/check_doc_commands.py`, and each console
script's options are looked up in its ``--help`` (the installed copy), each node parameter
in the node's ``--help``, each script's options in its argparse calls, each repository path
on disk. Running the commands is the script's job (minutes): ``.venv/bin/python
scripts/check_doc_commands.py``.
"""

import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, '..')
sys.path.insert(0, os.path.join(ROOT, 'scripts'))
import check_doc_commands as check  # noqa: E402, I100


@pytest.fixture(scope='module')
def helps():
    """{console script: its --help text}, from the installed scripts next to python."""
    out = {}
    for name in check.console_scripts(ROOT):
        proc = subprocess.run([os.path.join(os.path.dirname(sys.executable), name), '--help'],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        out[name] = proc.stdout
    return out


def test_every_documented_command_names_existing_scripts_options_and_files(helps):
    assert check.static_problems(helps, ROOT) == []


BAD_DOC = """
Some text with `cable-balance-plan --strat 1 2 3` inline.

```bash
.venv/bin/cable-balance-plan --start 0.5 -0.3 1.1 --goal -0.1 0.45 0.3 --final-tim 1
.venv/bin/cable-balance-planner --ros-args -p no_such_parameter:=1.0 --params-file config/nope.yaml
ros2 run cable_balance_planner no_such_node
ros2 topic echo /cable_balance_planner/no_such_topic
cable-balance-simulate --help
.venv/bin/python scripts/no_such_script.py
.venv/bin/python scripts/paper_comparison.py --no-such-option
.venv/bin/python -m pytest -q test/test_no_such_file.py
```

[a link](no_such_page.md), [another](../../outside.md), [a heading](../README.md#no-such-heading)
"""


def test_the_check_reports_each_wrong_name(helps, tmp_path):
    (tmp_path / 'doc').mkdir()
    (tmp_path / 'doc' / 'bad.md').write_text(BAD_DOC)
    for name in ('setup.py', 'README.md'):
        (tmp_path / name).write_text(open(os.path.join(ROOT, name)).read())
    for name in ('scripts/paper_comparison.py', 'config/robot.yaml'):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(open(os.path.join(ROOT, name)).read())
    problems = check.static_problems(helps, str(tmp_path), files=['doc/bad.md'])
    expected = ['its --help names no option --strat', 'its --help names no option --final-tim',
                'unknown parameter no_such_parameter', 'no such file config/nope.yaml',
                "no executable 'no_such_node'", 'no topic /cable_balance_planner/no_such_topic',
                'no console script cable-balance-simulate',
                'no such file scripts/no_such_script.py', 'declares no option --no-such-option',
                'no such file test/test_no_such_file.py',
                'link no_such_page.md: no such file', 'points outside the repository',
                'link ../README.md#no-such-heading: no such heading']
    assert [e for e in expected if not any(e in p for p in problems)] == []
    assert len(problems) == len(expected), problems


def test_the_readme_test_command_is_the_one_ci_runs(tmp_path):
    assert check.readme_problems(ROOT) == []
    (tmp_path / '.ci').mkdir()
    (tmp_path / '.ci' / 'run').write_text('.venv/bin/python -m pytest -q -x\n')
    (tmp_path / 'README.md').write_text(open(os.path.join(ROOT, 'README.md')).read())
    assert any('not the one .ci/run runs' in p for p in check.readme_problems(str(tmp_path)))


def test_blocks_and_their_markers_decide_what_runs():
    text = '\n'.join([
        '```bash', 'export A=1', '# a comment', 'echo one \\', '    two   # exits 3', '```',
        '<!-- doc-check: slow -->', '```sh', 'python3 bench.py', '```',
        '```', 'cable-balance-plan --start X Y Z', '```',
        '```bash', 'ros2 run cable_balance_planner plan --help', '.venv/bin/python -m pytest -q',
        '.venv/bin/python -m pytest -q test/test_cli.py', '```'])
    blocks = check.extract_blocks(text)
    assert [(b.lang, b.marker) for b in blocks] == [
        ('bash', ''), ('sh', 'slow'), ('', ''), ('bash', '')]
    assert blocks[0].commands == [(2, 'export A=1'), (4, 'echo one two   # exits 3')]
    assert check.classify(blocks[0].commands[1][1]) == ('', 3)
    assert blocks[2].commands == []                    # a usage synopsis is never run
    reasons = [check.classify(c)[0] for _, c in blocks[3].commands]
    assert reasons[0].startswith('needs a ROS 2 install')
    assert reasons[1].startswith('the whole test suite')
    assert reasons[2] == ''


def test_a_block_script_stops_at_the_first_unexpected_exit(tmp_path):
    script = check.block_script([(1, 'true', 0), (2, '(exit 3)', 3), (3, 'false', 0),
                                 (4, 'touch never', 0)], background=False)
    proc = subprocess.run(['bash', '-c', script], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == check.FAILED
    assert 'doc-check: exit 1 at command 2: false' in proc.stderr
    assert not (tmp_path / 'never').exists()


def test_a_failed_block_names_its_failing_command(tmp_path):
    block = check.Block('doc/x.md', 1, 'bash', '', [])
    commands = [(2, 'X=1', 0), (3, 'test "$X" = 1', 0), (4, '[ "$X" = 2 ]', 0), (5, 'true', 0)]
    failed, _, tail = check.run_block(block, commands, str(tmp_path), dict(os.environ), 60, 1)
    assert failed == 2 and 'at command 2' in tail
    assert check.run_block(block, commands[:2], str(tmp_path), dict(os.environ), 60, 1)[0] is None
