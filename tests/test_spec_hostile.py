"""Grid specs written to hurt (issue 33, items 3, 4 and 8, and its property test): duplicate
keys, alias bombs, huge grids, oversized networks, and random YAML / random edits of the
shipped grids, which must load or be one GridSpecError line (exit 2 through `tasrp run`,
the database untouched)."""

from __future__ import annotations

import hashlib
import random
from datetime import timedelta

import pytest
import yaml
from entrypoint import ROOT, SMOKE_GRID, run_tasrp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tasrp.config import ConfigError, make_run_config
from tasrp.platform.grid import MAX_ALIAS_NODES, GridSpecError, parse_grid

SHIPPED = sorted((ROOT / "experiments").glob("*.yaml"))
SMOKE = SMOKE_GRID.read_text()
# A 9-level "billion laughs" under a known key: 9**9 strings from 574 bytes (before the fix:
# over 200 s and 2.5 GB, formatting the whole value into its error).
BOMB = (
    "# a 9-level alias bomb" + "." * 34 + "\n"
    "name: bomb\ndescription:\n"
    '  - &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n'
    + "".join(
        f"  - &{name} [{', '.join([f'*{prev}'] * 9)}]\n"
        for prev, name in zip("abcdefgh", "bcdefghi", strict=True)
    )
    + "grid: {algorithm: [mappo], seed: [0]}\nbudget: {total_env_steps: 1152}\n"
)
MILLION = (
    "name: million\n"
    "grid: {algorithm: [mappo, happo, hatrpo, macpo, tasrp, tasrp-no-teacher, tasrp-no-gate,"
    " tasrp-no-residual, tasrp-no-cost, tasrp-no-gate-no-cost], scenario: [mixed, random,"
    f" blocking, gate], noise: [clean, noisy], seed: [{', '.join(map(str, range(12_500)))}]}}\n"
    "base: {train: {num_envs: 16, hidden_sizes: [32, 32]}}\n"
    "budget: {total_env_steps: 1152}\n"
)


def reject(text: str) -> GridSpecError:
    with pytest.raises(GridSpecError) as caught:
        parse_grid(text, "x.yaml")
    return caught.value


def test_a_duplicate_key_is_refused_naming_the_key_and_both_lines():
    text = SMOKE.replace("  train:\n", "  train:\n    num_envs: 32\n", 1)
    assert text != SMOKE
    lines = text.splitlines()
    first = lines.index("    num_envs: 32") + 1
    second = next(i for i, line in enumerate(lines, 1) if line.startswith("    num_envs: 16"))
    err = reject(text)
    assert err.key == "base.train.num_envs"
    assert f"repeated at lines {first} and {second}" in str(err)


def test_a_duplicate_name_is_refused():
    assert reject("name: a\n" + SMOKE).key == "name"


def test_the_cli_refuses_a_duplicate_key_with_exit_2_and_no_database(tmp_path):
    spec = tmp_path / "dup.yaml"
    spec.write_text(SMOKE + "budget: {total_env_steps: 2304}\n")
    result = run_tasrp("run", str(spec), "--queue-only", "--db", "t.db", cwd=tmp_path)
    assert result.returncode == 2
    [line] = result.stderr.strip().splitlines()
    assert "key `budget`: got 'repeated at lines" in line and not (tmp_path / "t.db").exists()


def test_merge_keys_and_anchors_used_once_still_load():
    grid = parse_grid(
        SMOKE.replace("seed: [0]", "seed: &seeds [0, 1]").replace(
            "  train:\n", "  tasrp: &empty {}\n  trust_region: *empty\n  train:\n", 1
        ),
        "x.yaml",
    )
    assert len(grid.cells) == 4


def test_an_alias_bomb_is_refused_by_its_expansion():
    assert len(BOMB.encode()) == 574
    err = reject(BOMB)
    assert err.key == "description" and f"at most {MAX_ALIAS_NODES} more" in str(err)


def test_a_recursive_alias_is_refused():
    assert reject("name: r\ngrid: {algorithm: &a [*a], seed: [0]}\n").key == "grid.algorithm"


def test_a_million_cell_grid_is_refused_before_expanding():
    err = reject(MILLION)
    assert err.key == "grid" and "1000000 cells" in str(err)
    assert "at most 100000 cells (tasrp run --max-cells N raises the cap)" in str(err)


def test_max_cells_caps_and_raises_through_the_cli(tmp_path):
    refused = run_tasrp(
        "run", str(SMOKE_GRID), "--queue-only", "--max-cells", "1", "--db", "t.db", cwd=tmp_path
    )
    assert refused.returncode == 2 and "at most 1 cells" in refused.stderr
    assert not (tmp_path / "t.db").exists()
    taken = run_tasrp(
        "run", str(SMOKE_GRID), "--queue-only", "--max-cells", "2", "--db", "t.db", cwd=tmp_path
    )
    assert taken.returncode == 0, taken.stderr


def test_an_error_formats_only_what_it_shows():
    nested: list = []
    nested.append(nested)
    err = GridSpecError("x.yaml", "k", [list(range(10**6)), nested, "y" * 10**6], "nothing")
    assert len(str(err)) < 300


@pytest.mark.parametrize(
    "hidden", [[100_000, 100_000], [0, 256], [256] * 17, []], ids=["wide", "zero", "deep", "none"]
)
def test_network_sizes_have_a_range(hidden):
    with pytest.raises(ConfigError) as caught:
        make_run_config("mappo", train={"hidden_sizes": hidden})
    assert caught.value.key == "train.hidden_sizes"
    assert "1 to 16 layer widths, each in [1, 16384]" in str(caught.value)
    text = SMOKE.replace("hidden_sizes: [32, 32]", f"hidden_sizes: {hidden}")
    assert reject(text).key == "base.train.hidden_sizes"


def test_the_papers_network_is_in_range():
    assert make_run_config("mappo", train={"hidden_sizes": [256, 256]}).train.hidden_sizes == (
        256, 256,
    )


# --- property test: random documents and random edits either load or are one line ---------

SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True),
    st.text(max_size=20),
)
KEYS = st.sampled_from(
    ["name", "base", "train", "env", "grid", "algorithm", "seed", "eval", "budget",
     "total_env_steps", "num_envs", "hidden_sizes", "max_attempts", "<<", "x"]
)
DOCUMENTS = st.recursive(
    SCALARS, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(KEYS, inner, max_size=5),
    max_leaves=30,
)
YAML_TEXT = st.text(alphabet=st.sampled_from(list("ab:&*!<-[]{},'\"#|>?%@ \n\t019.e")),
                    max_size=120)


def _mutate(text: str, rng: random.Random) -> str:
    lines = text.splitlines(keepends=True)
    for _ in range(rng.randint(1, 3)):
        if not lines:
            break
        where = rng.randrange(len(lines))
        kind = rng.randrange(5)
        if kind == 0:
            del lines[where]
        elif kind == 1:
            lines.insert(where, lines[rng.randrange(len(lines))])  # a duplicate key, often
        elif kind == 2:
            head = lines[where].split(":", 1)[0]
            value = rng.choice(["-1", "0", "1e9", "[]", "{}", "*x", "&x 3", "'", "~", "2**31",
                                "[0, 0]", "!!binary AA==", "2026-02-30", "99999999999999"])
            lines[where] = f"{head}: {value}\n"
        elif kind == 3:
            cut = rng.randrange(len(lines[where]) + 1)
            lines[where] = lines[where][:cut] + rng.choice("\t:-[]{}&*!|>'\"#") + lines[where][cut:]
        else:
            lines = lines[:where]
    return "".join(lines)


MUTATIONS = st.tuples(st.sampled_from(SHIPPED), st.integers(0, 2**32 - 1)).map(
    lambda pair: _mutate(pair[0].read_text(), random.Random(pair[1]))
)
PROPERTY = settings(
    max_examples=150, deadline=timedelta(seconds=1), derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _loads_or_one_line(text: str) -> None:
    try:
        parse_grid(text, "x.yaml")
    except GridSpecError as err:
        message = str(err)
        assert "\n" not in message and message.startswith("x.yaml: key `"), message
        assert len(message) < 1000


@PROPERTY
@given(DOCUMENTS)
def test_random_documents_load_or_are_one_line(document):
    _loads_or_one_line(yaml.safe_dump(document))


@PROPERTY
@given(YAML_TEXT)
def test_random_yaml_text_loads_or_is_one_line(text):
    _loads_or_one_line(text)


@PROPERTY
@given(MUTATIONS)
def test_random_edits_of_the_shipped_grids_load_or_are_one_line(text):
    _loads_or_one_line(text)


def test_rejected_edits_through_the_cli_are_exit_2_one_line_and_leave_the_database(tmp_path):
    assert run_tasrp("run", str(SMOKE_GRID), "--queue-only", "--db", "t.db", cwd=tmp_path)\
        .returncode == 0
    db = tmp_path / "t.db"
    digest = hashlib.sha256(db.read_bytes()).hexdigest()
    rng = random.Random(33)
    edits = [BOMB, MILLION]
    while len(edits) < 4:
        text = _mutate(SMOKE, rng)
        try:
            parse_grid(text, "x.yaml")
        except GridSpecError:
            edits.append(text)
    for number, text in enumerate(edits):
        spec = tmp_path / f"edit{number}.yaml"
        spec.write_text(text)
        result = run_tasrp("run", str(spec), "--queue-only", "--db", "t.db", cwd=tmp_path)
        assert result.returncode == 2, (text, result.stderr)
        [line] = result.stderr.strip().splitlines()
        assert line.startswith(f"tasrp: {spec}: key `")
        assert hashlib.sha256(db.read_bytes()).hexdigest() == digest
