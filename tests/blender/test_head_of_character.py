"""Issue 6 in Blender: only the vertex group of a full character moves; EMPTY, AUTO and Show Alignment agree.

One Blender process (scenario "character") runs the character on every line; Auto on a moved FLAME against the
oracle (the engine's fit; scenario "auto_on_moved_flame") runs on the primary line (docs/blender.md, Tests).
"""

import pytest

TOL_ORACLE_CM = 1e-5 * 100  # the oracle's 1e-5 m, in the character's centimetres


def test_vertex_group_empty_auto_and_show_alignment(blender, params):
    info = blender.run("character", **params)
    # A head-sized sphere under AUTO is refused by Animate and Show Alignment; nothing changed (scenario).
    assert "head" in info["not_a_head"]["animate"].lower() and "head" in info["not_a_head"]["show"].lower()
    assert "needs an Empty" in info["no_empty"] and "scaled unevenly" in info["uneven"]
    assert "has no vertex group 'Nope'" in info["bad_group"]
    # EMPTY placed by hand = the exact training space: the group moves as the oracle, scaled by its weights.
    assert info["empty_vs_oracle_cm"] <= TOL_ORACLE_CM, info
    assert info["empty_moved_cm"] > 0.05 and info["auto_moved_cm"] > 0.05, info
    # Show Alignment's Empty, used as EMPTY, reproduces AUTO's run (its matrix through float32 world matrices).
    assert info["show_vs_auto_cm"] <= 1e-3, info
    print(f"\n[scantalk] character: EMPTY vs oracle {info['empty_vs_oracle_cm']:.2e} cm, Show Alignment vs AUTO "
          f"{info['show_vs_auto_cm']:.2e} cm, AUTO confidence {info['auto_confidence']:.2f}")


@pytest.mark.primary_line  # the engine's head fit on a plain mesh: the same on every line (Auto in Blender: above)
def test_auto_on_flame_moved_into_millimetres_gives_the_oracle_within_2_mm(blender, params):
    # AUTO on FLAME moved into millimetres, Z up, turned and far away gives, mapped back, the oracle's output
    # to within 2 mm: every vertex at every checked frame.
    moved = blender.run("auto_on_moved_flame", **params)
    assert moved["max"] <= 2.0, moved
    print(f"\n[scantalk] AUTO on moved FLAME vs oracle: mean {moved['mean']:.2f} mm, max {moved['max']:.2f} mm "
          f"(confidence {moved['confidence']:.2f})")
