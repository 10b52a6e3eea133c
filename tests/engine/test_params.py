from dataclasses import dataclass, field, fields

import pytest

from capture2mesh.engine.params import cache_relevant, flat_params, nested_config, runtime, setting


@dataclass(frozen=True)
class Inner:
    size: int = setting(4, "A size.", minimum=1, name="inner_size")
    on: bool = setting(True, "A switch.")
    depth: float = setting(2.0, "Read only while `on`.", only_if="on")
    fixed: int = 7  # the library's own choice: no stage setting


@dataclass(frozen=True)
class Outer:
    steps: int = setting(10, "Steps.")
    inner: Inner = field(default_factory=Inner)


@dataclass(frozen=True)
class Own:
    threads: int = runtime(0, "Threads.")


Flat = flat_params("Flat", Outer, __name__, extra=Own)


def test_flat_params_carry_the_nested_settings_once_with_their_defaults_and_metadata():
    assert [f.name for f in fields(Flat)] == ["steps", "inner_size", "on", "depth", "threads"]
    assert Flat().inner_size == 4 and Flat.__module__ == __name__
    depth = next(f for f in fields(Flat) if f.name == "depth")
    assert depth.metadata["only_if"] == "on" and depth.metadata["help"] == "Read only while `on`."
    assert "threads" not in cache_relevant(Flat())


def test_the_nested_config_takes_the_flat_values_and_defaults_where_a_switch_is_off():
    assert nested_config(Outer, Flat(steps=3, inner_size=9, depth=5.0)) == Outer(3, Inner(size=9, depth=5.0))
    assert nested_config(Outer, Flat(on=False, depth=5.0)) == Outer(inner=Inner(on=False))  # depth unread: default


def test_two_settings_with_one_flat_name_are_refused():
    @dataclass(frozen=True)
    class Clash:
        steps: int = setting(1, "Steps.")
        inner: Inner = field(default_factory=Inner)
        inner_size: int = setting(2, "The same name as Inner.size's.")

    with pytest.raises(TypeError, match="inner_size"):
        flat_params("Clash", Clash, __name__)
