# The demo build: the embedded sample (rendered pick-and-drop scenes), every episode.
# Paths are relative to this file.
version: 1
output: ../out/demo
camera: observation/image
pipeline:
  seed: 0
datasets:
  - path: ../sample/oxs_tabletop/1.0.0
    # The sample is not an OXE dataset, so the registry has no rate for it.
    control_hz: 10
    # Both of the sample's splits, to show a build across splits. An entry without
    # `splits:` takes train only (OXE's test and val splits are for evaluation).
    splits: [train, val]
