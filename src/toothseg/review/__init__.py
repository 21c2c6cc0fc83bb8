"""Review and correct segmentations: :mod:`.edits` (the corrections, pure
functions on per-face labels), :mod:`.store` (a ``toothseg segment`` output folder: load, save
with originals kept, an edit log and stale-save refusal); the web app sits on top of them."""
