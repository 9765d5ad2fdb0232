"""Small utilities shared across layers: closing (:mod:`.closing`), pacing a replay
(:mod:`.pacing`), paths (:mod:`.paths`), the terminal (:mod:`.terminal`), files a user names
(:mod:`.inputs`), RMS and its tables (:mod:`.metrics`), figures (:mod:`.plotting`) and batch
jobs (:mod:`.batch`)."""
