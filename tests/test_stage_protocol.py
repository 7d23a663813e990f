"""The stage protocol's optional hooks are found by isinstance on the declared protocols."""

from __future__ import annotations

from bubblebatch.model.stage import ChecksFinite, GridSource, KeepsOwnArrays


def test_the_water_stage_provides_every_optional_hook_and_the_bubble_stage_none():
    from bubblebatch.bubbles.stage import BubbleStage
    from bubblebatch.water.stage import WaterStage

    for hook in (KeepsOwnArrays, GridSource, ChecksFinite):
        assert issubclass(WaterStage, hook), hook.__name__
        assert not issubclass(BubbleStage, hook), hook.__name__


def test_a_stage_without_a_hook_is_not_taken_for_one():
    class Plain:
        name = "plain"

        def sync_state(self, state):
            pass

    assert isinstance(Plain(), KeepsOwnArrays)
    assert not isinstance(Plain(), GridSource) and not isinstance(Plain(), ChecksFinite)
