# An example OpenX-Sound subset over OXE downloads (edit the paths to your mirror).
# Every key is documented in schemas/manifest.schema.json.
version: 1
output: /data/openx-sound/v1
# The camera view fed to the V2A model is, by default, each dataset's first 8-bit RGB view
# that is not blank (depth and placeholder views are passed over; `plan` says which and
# why). Name one with `camera:` here or per dataset, as the exact feature key; one here
# is every dataset's unless its entry names its own.
camera: observation/image
pipeline:
  # The model pack (a folder with pack.json; relative to this file). Absent: the embedded
  # reference pack, a placeholder. pipelines/mmaudio/README.md makes MMAudio's.
  pack: ../packs/mmaudio-small-16k
  seed: 20260317
  # How planning reads records: skim (seek past frames) or full. Default: skim for
  # datasets in object storage, full for local ones.
  planning: skim
  # Shards close at ~256 MB or 128 episodes, whichever comes first (the defaults).
  shard_mb: 256
  shard_episodes: 128
datasets:
  # Google's RT-1 data: 3 Hz from the OXE registry; all episodes whose instruction
  # mentions a contact-rich verb.
  - path: /data/oxe/fractal20220817_data/0.1.0
    # The name used in outputs (default: dataset_info.json's name).
    name: fractal
    episodes:
      instruction: { contains: ["Drop", "place", "knock", "close"], ignore_case: true }
      # Only episodes whose skill (manifests/skills.yaml) is one of these.
      skills: [pick_block, place_bowl, drop_block, knock_bottle, close_drawer]
  # BridgeData V2 (Berkeley copy): a seeded random sample of 2000 training episodes.
  - path: /data/oxe/bridge_dataset/1.0.0
    splits: [train]
    camera: observation/image_0
    episodes:
      sample: { k: 2000, seed: 7 }
  # An explicit rate (the registry lists asu_table_top at 12.5 Hz; a manifest rate that
  # differs from the registry is warned about) and explicit index ranges.
  - path: /data/oxe/asu_table_top_converted_externally_to_rlds/0.1.0
    control_hz: 12.5
    episodes:
      ranges: ["0..100", "250..=299"]
      # Episodes by identity, unioned with the ranges.
      ids: ["asu_table_top/episode_9"]
