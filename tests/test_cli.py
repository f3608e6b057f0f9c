"""Tests for cli.py and the command lines built with it: every flag explained, defaults from the dataclasses,
config.json. Fast: parsers and small files only, no simulation or training."""

import argparse
import dataclasses
import json
from dataclasses import dataclass, field

import pytest

import bench
import cli
import cotrain
import evaluate
import sim_env
import teleop


def actions(parser: argparse.ArgumentParser):
    """Every action of the parser and of its subcommands' parsers, -h excepted."""
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        yield parser.prog, action
        if isinstance(action, argparse._SubParsersAction):
            yield from ((parser.prog, a) for a in action._choices_actions)  # the subcommands' own lines
            for sub in action.choices.values():
                yield from actions(sub)


@pytest.mark.parametrize("module", [cotrain, evaluate, teleop, sim_env, bench], ids=lambda m: m.__name__)
def test_every_flag_has_help(module):
    parser = module.build_parser()
    missing = [f"{prog} {'/'.join(a.option_strings) or a.dest}" for prog, a in actions(parser)
               if not (a.help or "").strip()]  # argparse.SUPPRESS (bench's child-process flags) counts: on purpose
    assert missing == []
    parser.format_help()  # every help string formats (a stray % would raise here)


@dataclass
class Small:
    steps: int = 10               # optimizer steps
    lr: float | None = None       # learning rate; None: the preset's,
                                  # which depends on the preset
                                  # and nothing else

    # a comment of its own, not the field's above
    size: tuple[int, int] = (2, 3)  # (H, W); a 50% crop
    names: tuple[str, ...] = ("a", "b")  # some names
    tags: list[str] = field(default_factory=list)  # some tags
    quiet: bool = False           # say less
    # a comment at the fields' indentation: not quiet's
    uncommented: int = 0


def test_field_help_reads_trailing_comments_and_their_continuation_lines():
    assert cli.field_help(Small) == {
        "steps": "optimizer steps",
        "lr": "learning rate; None: the preset's, which depends on the preset and nothing else",
        "size": "(H, W); a 50% crop", "names": "some names", "tags": "some tags", "quiet": "say less"}


def test_a_field_without_a_comment_cannot_become_a_flag():
    with pytest.raises(TypeError, match="Small.uncommented has no comment"):
        cli.add_field(argparse.ArgumentParser(), Small, "uncommented")
    cli.add_field(argparse.ArgumentParser(), Small, "uncommented", help="explicit")  # an explicit help is fine


def test_add_field_takes_type_default_and_help_from_the_dataclass():
    p = argparse.ArgumentParser()
    for f in dataclasses.fields(Small):
        if f.name != "uncommented":
            cli.add_field(p, Small, f.name)
    assert vars(p.parse_args([])) == {k: v for k, v in dataclasses.asdict(Small()).items() if k != "uncommented"}
    args = p.parse_args(["--steps", "5", "--lr", "0.1", "--size", "4", "5", "--names", "x", "--tags", "t", "u",
                         "--quiet"])
    assert (args.steps, args.lr, args.size, args.names, args.tags, args.quiet) == (5, 0.1, (4, 5), ("x",),
                                                                                   ["t", "u"], True)
    text = " ".join(p.format_help().split())
    assert "optimizer steps (default: 10)" in text and "a 50% crop (default: 2 3)" in text
    assert "None: the preset's, which depends on the preset and nothing else" in text


def test_train_config_defaults_come_from_the_dataclass():
    cfg, d = cotrain.parse_args(["--mobile", "m"]), cotrain.TrainConfig()
    assert cfg.mobile == ["m"]
    for f in dataclasses.fields(d):
        if f.name != "mobile":
            assert getattr(cfg, f.name) == getattr(d, f.name), f.name
    assert cotrain.parse_args(["--mobile", "m", "--image-size", "60", "80"]).image_size == (60, 80)


def test_evaluate_config_defaults_come_from_the_dataclass():
    cfg, d = evaluate.parse_args(["--sim", "--ckpt", "c.ckpt"]), evaluate.Config()
    assert cfg.sim and cfg.ckpt == "c.ckpt"
    for f in dataclasses.fields(d):
        if f.name not in ("sim", "ckpt"):
            assert getattr(cfg, f.name) == getattr(d, f.name), f.name
    assert not evaluate.parse_args(["--robot", "--ckpt", "c", "--blocking-queries"]).background


def test_save_config_writes_the_whole_config_as_json_atomically(tmp_path):
    cfg = teleop.Config(image_size=(60, 80), park_push=(0.1, 0.0, 0.0))
    path = cli.save_config(cfg, tmp_path)
    assert path == tmp_path / "config.json"
    written = json.loads(path.read_text())
    expected = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}
    assert written == expected and written["cameras"] == list(cfg.cameras)
    assert list(written) == sorted(written)
    cli.save_config(dataclasses.replace(cfg, episodes=3), tmp_path)  # a second run's replaces the first one's
    assert json.loads(path.read_text())["episodes"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]  # no temporary file left


def test_a_config_json_that_fails_to_land_leaves_the_old_one_whole(tmp_path, monkeypatch):
    """Written in place (open, write) a crash would leave a truncated config.json; written aside and renamed,
    the old file stays until the new one is complete."""
    cfg = teleop.Config()
    cli.save_config(cfg, tmp_path)
    before = (tmp_path / "config.json").read_text()

    def crash(*args):
        raise OSError("disk full")

    monkeypatch.setattr(cli.os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        cli.save_config(dataclasses.replace(cfg, episodes=7), tmp_path)
    assert (tmp_path / "config.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]
