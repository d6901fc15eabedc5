"""The atheris harness (tests/atheris_link.py) runs its seeds and some random inputs without a
finding, so the one fuzz harness of the parser keeps up with the code it drives."""

from __future__ import annotations

import atheris_link
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def test_every_seed_passes_the_harness() -> None:
    decoded = {name: atheris_link.run(data) for name, data in atheris_link.seeds().items()}
    assert all(n == 1 for k, n in decoded.items() if k != "seed-all"), decoded
    assert decoded["seed-all"] >= 4, decoded  # later steering bytes fall inside frames


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600))
def test_random_inputs_pass_the_harness(data: bytes) -> None:
    atheris_link.one_input(data)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(sorted(atheris_link.seeds())), max_size=6), st.binary(max_size=8))
def test_seed_streams_with_junk_pass_the_harness(names: list[str], junk: bytes) -> None:
    all_seeds = atheris_link.seeds()
    atheris_link.one_input(b"\x40\x00" + junk.join(all_seeds[n][2:] for n in names))
