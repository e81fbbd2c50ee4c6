import pytest

from playful.synth.config import SynthConfig, parse_size


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"size": (321, 240)}, "even width and height"),
        ({"fps": 0}, "--fps must be in"),
        ({"kind": "juggle"}, "choose one of play, push, stack"),
        ({"codec": "vp9"}, "choose one of h264, hevc"),
        ({"recordings": 0}, "--recordings must be at least 1"),
        ({"seconds": -1}, "--seconds must be positive"),
        ({"hfov": 160}, "needs --fisheye"),
        ({"env": ()}, "--env needs"),
        ({"chapter_seconds": 0}, "--chapter-seconds must be positive"),
    ],
)
def test_bad_arguments_are_refused_with_the_flag_named(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        SynthConfig(out=tmp_path, **kwargs)


def test_frame_rate_is_exact_rational(tmp_path):
    from fractions import Fraction

    assert SynthConfig(out=tmp_path, fps=29.97).frame_rate == Fraction(30000, 1001)
    assert SynthConfig(out=tmp_path, fps=59.94).frame_rate == Fraction(60000, 1001)
    assert SynthConfig(out=tmp_path, fps=23.976).frame_rate == Fraction(24000, 1001)
    assert SynthConfig(out=tmp_path, fps=30000 / 1001).frame_rate == Fraction(30000, 1001)
    assert SynthConfig(out=tmp_path, fps=10).frame_rate == 10
    assert SynthConfig(out=tmp_path, fps=12.5).frame_rate == Fraction(25, 2)


def test_parse_size():
    assert parse_size("320x240") == (320, 240)
    assert parse_size("640X480") == (640, 480)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size("320,240")


def test_worker_count_never_exceeds_recordings(tmp_path):
    assert SynthConfig(out=tmp_path, recordings=1, workers=8).worker_count == 1
    assert SynthConfig(out=tmp_path, recordings=5, workers=2).worker_count == 2
