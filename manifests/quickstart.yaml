# docs/quickstart.md's first real build: ten episodes of Berkeley's cable routing (a Franka
# routing a cable through clips; 10 Hz by the OXE registry), read in place from OXE's public
# bucket: nothing is downloaded first, and only the ten records are read whole.
version: 1
output: ../out/quickstart
datasets:
  - path: gs://gresearch/robotics/berkeley_cable_routing/0.1.0
    episodes:
      ranges: ["0..10"]
