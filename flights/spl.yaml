# Static Point Landing (the paper's SPL): the pad stands still.
name: spl
description: Static pad; the drone starts about 1 m above and up to 1.5 m away.
scenario: spl
episode_s: 20
pad:
  path: {kind: static}
