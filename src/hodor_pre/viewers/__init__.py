"""Viewers of a slot-tree cache, for a person checking what precompute made.

- `cache_summary`: `hodor inspect-cache`'s summary, and `CacheView`, the read-only view of a cache both
  viewers share;
- `tree_figure`: `hodor inspect-tree`, slot trees drawn on their frames as a PNG, a contact sheet or a
  video, painted by `painting` with the primitives of `drawing`;
- `video`: the toolkit's mp4 writer, also used for evaluation videos.
"""
