from dataclasses import fields

from capture2mesh.engine.params import cache_relevant
from stages.train import TrainParams, train_config


def test_the_stages_hi_neus_parameters_reach_the_library_config():
    params = TrainParams(hi_neus=True, buffer_resolution=32, refresh_every=7, geo_start=11, w_geo=0.5,
                         geo_queries="weights", geo_margin=2.0, geo_contrast=0.5, geo_points=77, w_surf=0.3, w_global=0.4,
                         geo_reverse=0.5, geo_solid=3.0)
    config = train_config(params).hi_neus
    assert (config.resolution, config.refresh_every, config.start_step) == (32, 7, 11)
    assert (config.w_geo, config.queries, config.margin, config.contrast) == (0.5, "weights", 2.0, 0.5)
    assert (config.w_surf, config.w_global, config.points, config.reverse_weight) == (0.3, 0.4, 77, 0.5)
    assert config.solid_depth == 3.0


def test_every_training_parameter_is_documented():
    for field in fields(TrainParams):
        assert field.metadata.get("help"), f"train.{field.name} has no help text"


def test_auto_colour_precision_is_bfloat16_only_where_the_device_runs_it_natively():
    auto = TrainParams(color_precision="auto")
    assert train_config(auto, native_bfloat16=True).model.color_precision == "bfloat16"
    assert train_config(auto, native_bfloat16=False).model.color_precision == "float32"
    assert train_config(TrainParams(), native_bfloat16=True).model.color_precision == "float32"  # the default
    assert train_config(TrainParams(color_precision="float32"), native_bfloat16=True).model.color_precision == "float32"


def test_the_plain_backbone_reads_no_hi_neus_setting_and_keys_none():
    plain, other = TrainParams(hi_neus=False), TrainParams(hi_neus=False, buffer_resolution=64, w_geo=0.5, geo_margin=2.0)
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
