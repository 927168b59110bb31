from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Literal

import pytest

from toolkit.core.config import add_arguments, from_args, from_dict, param, replace, to_dict
from toolkit.core.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    cell_m: float = param(40.0, "cell side [m]")


@dataclass(frozen=True)
class Outer:
    size: int = param(128, "pixels")
    mode: Literal["keep", "erase"] = param("keep", "mask mode")
    sweep: tuple[int, ...] = param((50, 100), "window sides [px]")
    name: str | None = param(None, "optional name")
    flag: bool = param(False, "a switch")
    inner: Inner = field(default_factory=Inner)


class TestFromDict:
    def test_defaults_and_nested(self) -> None:
        cfg = from_dict(Outer, {"size": 64, "inner": {"cell_m": 20}})
        assert cfg.size == 64 and cfg.inner.cell_m == 20.0 and cfg.mode == "keep"

    def test_unknown_key_lists_valid_options(self) -> None:
        with pytest.raises(ConfigError, match=r"unknown option\(s\) \['sise'\].*valid options"):
            from_dict(Outer, {"sise": 3})

    def test_nested_unknown_key(self) -> None:
        with pytest.raises(ConfigError, match="cell"):
            from_dict(Outer, {"inner": {"cell": 3}})

    @pytest.mark.parametrize(
        ("key", "value", "message"),
        [
            ("size", 1.5, "expects an integer"),
            ("size", True, "expects an integer"),
            ("mode", "blur", "must be one of"),
            ("sweep", "50", "expects a sequence"),
            ("flag", "yes", "true/false"),
        ],
    )
    def test_bad_values(self, key: str, value: object, message: str) -> None:
        with pytest.raises(ConfigError, match=message):
            from_dict(Outer, {key: value})

    def test_round_trip_through_json_types(self) -> None:
        cfg = from_dict(Outer, {"sweep": [1, 2, 3], "name": "x"})
        assert cfg.sweep == (1, 2, 3)
        assert from_dict(Outer, to_dict(cfg)) == cfg
        assert to_dict(cfg)["sweep"] == [1, 2, 3]

    def test_a_negative_seed_is_refused_by_name(self) -> None:
        @dataclass(frozen=True)
        class Seeded:
            seed: int = param(0, "seed")
            offset: int = param(0, "any integer")

        assert from_dict(Seeded, {"seed": 3, "offset": -3}) == Seeded(3, -3)
        with pytest.raises(ConfigError, match=r"Seeded.seed must be an integer >= 0 \(got -1\)"):
            from_dict(Seeded, {"seed": -1})

    def test_replace_checks_keys(self) -> None:
        cfg = replace(Outer(), size=32)
        assert cfg.size == 32
        with pytest.raises(ConfigError):
            replace(Outer(), nope=1)


class TestArguments:
    def test_flags_from_fields_override_only_what_is_set(self) -> None:
        parser = argparse.ArgumentParser()
        add_arguments(parser, Outer)
        args = parser.parse_args(["--size", "256", "--sweep", "1", "2", "--inner-cell-m", "10"])
        cfg = from_args(Outer, args)
        assert cfg == Outer(size=256, sweep=(1, 2), inner=Inner(10.0))

    def test_bool_and_choices(self) -> None:
        parser = argparse.ArgumentParser()
        add_arguments(parser, Outer)
        cfg = from_args(Outer, parser.parse_args(["--flag", "--mode", "erase"]))
        assert cfg.flag is True and cfg.mode == "erase"
        with pytest.raises(SystemExit):
            parser.parse_args(["--mode", "blur"])

    def test_nested_defaults_come_from_the_owner(self) -> None:
        # Regression: Owner's default_factory Inner(5.0) was replaced by Inner()'s 40.0.
        @dataclass(frozen=True)
        class Owner:
            inner: Inner = field(default_factory=lambda: Inner(5.0))

        parser = argparse.ArgumentParser()
        add_arguments(parser, Owner)
        assert from_args(Owner, parser.parse_args([])).inner.cell_m == 5.0
        assert from_args(Owner, parser.parse_args(["--inner-cell-m", "7"])).inner.cell_m == 7.0

    def test_base_is_kept_for_unset_flags(self) -> None:
        parser = argparse.ArgumentParser()
        add_arguments(parser, Outer)
        cfg = from_args(Outer, parser.parse_args([]), base=Outer(size=7))
        assert cfg.size == 7

    def test_percent_in_help_is_shown_literally(self) -> None:
        """Regression: a ``%`` in a field's help ("(seed 000: 10%)") or default crashed
        ``--help`` (argparse formats help strings with ``%``), e.g. ``mapdiag detect --help``."""

        @dataclass(frozen=True)
        class Percent:
            budget: float = param(0.1, "fraction queried (seed 000: 10%)")
            label: str = param("50%", "a default with a percent sign")

        parser = argparse.ArgumentParser()
        add_arguments(parser, Percent)
        text = parser.format_help()
        assert "(seed 000: 10%)" in text and "(default: 50%)" in text


@dataclass(frozen=True)
class Renamed:
    query_fraction: float = param(0.1, "fraction queried", "(0, 1]", was=("budget",))


class TestFormerNames:
    """A renamed field (``param(was=...)``): stored configs and the old flag still work."""

    def test_a_stored_config_with_the_former_name_loads(self) -> None:
        assert from_dict(Renamed, {"budget": 0.3}).query_fraction == 0.3
        assert from_dict(Renamed, {"budget": 0.3, "query_fraction": 0.3}).query_fraction == 0.3

    def test_both_names_with_different_values_are_refused(self) -> None:
        with pytest.raises(ConfigError, match="'budget' is the former name of 'query_fraction'"):
            from_dict(Renamed, {"budget": 0.3, "query_fraction": 0.5})

    def test_the_former_flag_is_the_same_option(self) -> None:
        parser = argparse.ArgumentParser()
        add_arguments(parser, Renamed)
        old = from_args(Renamed, parser.parse_args(["--budget", "0.4"]))
        new = from_args(Renamed, parser.parse_args(["--query-fraction", "0.4"]))
        assert old == new == Renamed(0.4)
        assert "--query-fraction QUERY_FRACTION, --budget QUERY_FRACTION" in parser.format_help()

    def test_an_error_names_both_spellings(self) -> None:
        parser = argparse.ArgumentParser()
        add_arguments(parser, Renamed)
        with pytest.raises(ConfigError, match=r"--query-fraction / --budget must be a number"):
            from_args(Renamed, parser.parse_args(["--budget", "2"]))


def test_key_dict_leaves_out_late_fields_at_their_defaults() -> None:
    from dataclasses import dataclass

    from toolkit.core.config import key_dict

    @dataclass(frozen=True)
    class Late:
        a: int = 1
        added: float = 0.0

    assert key_dict(Late(), ["added"]) == {"a": 1}
    assert key_dict(Late(added=2.0), ["added"]) == {"a": 1, "added": 2.0}
    assert key_dict(Late(a=3), []) == {"a": 3, "added": 0.0}
