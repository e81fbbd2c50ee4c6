"""The shared formatters, with values: every table and report prints its figures through them."""

from __future__ import annotations

import pytest

from playful.formatting import MISSING, byte_size, comma_list, fixed
from playful.shards.config import parse_bytes


@pytest.mark.parametrize(("value", "digits", "text"), [
    (0.12345, 3, "0.123"), (0.12355, 4, "0.1235"), (2, 1, "2.0"), (-0.5, 2, "-0.50"), (1e-5, 3, "0.000"),
    (12.3456, 0, "12"), (None, 3, MISSING),
])
def test_fixed_prints_digits_or_the_missing_mark(value, digits, text):
    assert fixed(value, digits) == text


def test_fixed_defaults_and_missing_mark():
    assert fixed(0.98765) == "0.988" and fixed(None) == "—" and fixed(None, missing="n/a") == "n/a"


@pytest.mark.parametrize(("values", "text"), [
    (("kitchen", "office"), "kitchen,office"), ((0.25, 0.6, 0.75, 1.0), "0.25,0.6,0.75,1"), ((), ""),
    (("BC",), "BC"), ((3, 4), "3,4"),
])
def test_comma_list(values, text):
    assert comma_list(values) == text


@pytest.mark.parametrize(("n", "text"), [
    (256_000_000, "256MB"), (10**9, "1GB"), (2 * 10**9, "2GB"), (1_500_000_000, "1500MB"), (64_000, "64KB"),
    (1500, "1500"), (2**20, "1048576"), (0, "0"),
])
def test_byte_size_reads_back_through_parse_bytes(n, text):
    assert byte_size(n) == text and parse_bytes(byte_size(n)) == n
