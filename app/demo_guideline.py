"""The demo project's annotation guideline (markdown; curators edit it in the annotate view)."""

GUIDELINE = """\
# Mangrove labelling guideline

Label what the **scanner saw**: each pixel of the spherical map is the nearest return in that
direction. Paint the class of that surface, not of what lies behind it.

## Classes (schema mangrove3d)

| key | class | paint |
|---|---|---|
| 0 | **Void** | never painted: pixels without a return are Void on their own |
| 1 | **Ground & Water** | mud, water surface, leaf litter, low flat ground |
| 2 | **Stem** | trunks and branches thicker than about 5 cm, up to where the crown starts |
| 3 | **Canopy** | leaves, twigs and thin branches in the crown |
| 4 | **Roots** | prop and aerial roots, pneumatophores sticking out of the mud |
| 5 | **Objects** | anything man-made: poles, boards, instruments, people |

## What to paint

1. Start from the seed patches and the pseudo-label: correct, do not repaint what is right.
2. Work **edges first**: stem against canopy, roots against ground. Use a small brush there,
   fill for large uniform areas.
3. A root that touches the ground is *Roots* up to the mud line; the mud itself is *Ground*.
4. Switch the layer (IRZ, N3, CAP) when a boundary is hard to see: normals (N3) show stems,
   curvature (CAP) shows thin roots.
5. Save often; every save is a version you can go back to.

## When to skip

- You cannot tell the class even with every layer: **skip** the review item (say why in the
  note) instead of guessing; a curator will look at it.
- Pixels far away (the sparse top rows), sky noise and mixed pixels at the edge of a trunk:
  leave them unlabelled; the 3D refinement fills them.
- The pseudo-label is already right: **accept** the item rather than painting over it.
"""
