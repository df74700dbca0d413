# An example OpenX-Sound subset over OXE downloads (edit the paths to your mirror).
# Every key is documented in schemas/manifest.schema.json.
version: 1
output: /data/openx-sound/v1
# The camera view fed to the V2A model is, by default, each dataset's first 8-bit RGB view
# that is not blank (depth and placeholder views are passed over; `plan` says which and
# why). Name one with `camera:` here or per dataset, as the exact feature key.
pipeline:
  seed: 20260317
  # Shards close at ~256 MB or 128 episodes, whichever comes first (the defaults).
  shard_mb: 256
  shard_episodes: 128
datasets:
  # Google's RT-1 data: 3 Hz from the OXE registry; all episodes whose instruction
  # mentions a contact-rich verb.
  - path: /data/oxe/fractal20220817_data/0.1.0
    episodes:
      instruction: { contains: ["drop", "place", "knock", "close"] }
  # BridgeData V2 (Berkeley copy): a seeded random sample of 2000 training episodes.
  - path: /data/oxe/bridge_dataset/1.0.0
    splits: [train]
    camera: observation/image_0
    episodes:
      sample: { k: 2000, seed: 7 }
  # A dataset whose rate the registry lacks, with explicit index ranges.
  - path: /data/oxe/asu_table_top_converted_externally_to_rlds/0.1.0
    control_hz: 12.5
    episodes:
      ranges: ["0..100", "250..=299"]
