from dataclasses import fields

from capture2mesh.engine.params import cache_relevant, describe
from stages.train import TrainParams, train_config


def test_the_stages_hi_neus_parameters_reach_the_library_config():
    params = TrainParams(hi_neus=True, buffer_resolution=32, refresh_every=7, geo_start=11, w_geo=0.5,
                         geo_queries="weights", geo_margin=2.0, geo_contrast=0.5, geo_points=77, w_surf=0.3,
                         w_global=0.4,
                         geo_reverse=0.5, geo_solid=3.0)
    config = train_config(params).hi_neus
    assert (config.buffer_resolution, config.refresh_every, config.geo_start) == (32, 7, 11)
    assert (config.w_geo, config.geo_queries, config.geo_margin, config.geo_contrast) == (0.5, "weights", 2.0, 0.5)
    assert (config.w_surf, config.w_global, config.geo_points, config.geo_reverse) == (0.3, 0.4, 77, 0.5)
    assert config.geo_solid == 3.0


def test_every_training_parameter_is_documented():
    for field in fields(TrainParams):
        assert field.metadata.get("help"), f"train.{field.name} has no help text"


def test_auto_colour_precision_is_bfloat16_only_where_the_device_runs_it_natively():
    auto = TrainParams(color_precision="auto")
    assert train_config(auto, native_bfloat16=True).model.color_precision == "bfloat16"
    assert train_config(auto, native_bfloat16=False).model.color_precision == "float32"
    assert train_config(TrainParams(), native_bfloat16=True).model.color_precision == "float32"  # the default
    assert train_config(TrainParams(color_precision="float32"),
                        native_bfloat16=True).model.color_precision == "float32"


def test_the_plain_backbone_reads_no_hi_neus_setting_and_keys_none():
    plain, other = TrainParams(hi_neus=False), TrainParams(hi_neus=False, buffer_resolution=64, w_geo=0.5,
                                                           geo_margin=2.0)
    assert cache_relevant(plain) == cache_relevant(other)  # one cached baseline whatever the refinement's settings
    assert train_config(plain) == train_config(other) and not train_config(plain).hi_neus.enabled
    assert "buffer_resolution" not in cache_relevant(plain) and "seed" in cache_relevant(plain)
    assert cache_relevant(TrainParams(buffer_resolution=64)) != cache_relevant(TrainParams())  # Hi-NeuS on: they count


def test_without_a_compiler_training_says_so_with_the_fix(monkeypatch, tmp_path):
    from capture2mesh.neural.native import library as native
    from stages.train import kernel_backend

    assert kernel_backend("cpu") == ("compiled C kernels", None)  # this machine has cc
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setenv("CAPTURE2MESH_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "/nonexistent/cc")
    backend, warning = kernel_backend("cpu")
    assert backend == "pytorch" and "5× slower" in warning and "Install a C compiler" in warning
    assert kernel_backend("cuda") == ("cuda", None)


def test_each_training_setting_has_one_default_the_librarys():
    from capture2mesh.neural.config import TrainConfig

    assert train_config(TrainParams()) == TrainConfig()  # the stage's defaults are the library config's
    library = {row["name"] for row in describe(TrainParams)} - {"device", "threads"}
    assert {"w_geo", "geo_margin", "buffer_resolution", "grid_levels", "hi_neus", "inv_s_floor"} <= library


def test_the_paper_preset_trains_the_equations_as_written():
    from capture2mesh.engine.pipeline import load_preset

    train = next(item for item in load_preset("paper").configure() if item.name == "train")
    config = train_config(train.params).hi_neus
    assert (config.geo_margin, config.geo_solid, config.geo_reverse) == (0.0, 0.0, 1.0)
    assert (config.w_geo, config.w_surf, config.w_global) == (0.01, 0.1, 0.1)
    preview = next(item for item in load_preset("preview").configure() if item.name == "extract")
    assert next(item for item in load_preset("paper").configure() if item.name == "extract").params == preview.params


def test_a_train_config_json_of_the_earlier_field_names_still_loads():
    import json
    from dataclasses import asdict

    from capture2mesh.neural.config import config_from_dict

    config = train_config(TrainParams(geo_margin=2.0, inv_s_floor=50.0))
    written = json.loads(json.dumps(asdict(config)))
    assert config_from_dict(written) == config
    written["hi_neus"]["margin"] = written["hi_neus"].pop("geo_margin")  # as a cached training of version 10 wrote it
    written["inv_s_floor_end"] = written.pop("inv_s_floor")
    assert config_from_dict(written) == config


def test_what_the_last_quarter_bought_is_said_in_dB_and_words():
    from stages.train import what_it_bought

    def curve(*psnr):
        return [{"step": 100 * (i + 1), "seconds": 30.0 * (i + 1), "psnr_holdout": p} for i, p in enumerate(psnr)]

    assert what_it_bought(curve(25.0)) is None  # the end alone: nothing to compare
    said = what_it_bought(curve(21.0, 23.0, 24.0, 24.05))
    assert said.startswith("+0.05 dB") and "24.00 → 24.05" in said and "last 30 s" in said and "levelling off" in said
    assert "still rising" in what_it_bought(curve(18.0, 20.0, 21.0, 22.0)) and "--minutes" in what_it_bought(
        curve(18.0, 20.0, 21.0, 22.0))
    assert "rising slowly" in what_it_bought(curve(21.0, 23.0, 24.0, 24.3))
