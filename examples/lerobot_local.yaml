# A LeRobot dataset on disk (codebase v3.0 or v2.1) that keeps the operator's commands in
# `action` and the measured joint positions in `observation.state` (e.g. a leader/follower
# recording made with lerobot-record).
#   python -m flows.run --config examples/lerobot_local.yaml
# Channels pair by identical names; give `channel_map` (YAML/JSON) when they differ.
source:
  kind: lerobot
  name: my_so101
  root: data/my_so101_dataset
  command_key: action
  state_key: observation.state
  # channel_map: examples/channel_map.yaml
train:
  settings: [state, command, hybrid, csdw]
  seeds: [0]
  steps: 2000
  batch_size: 64
  num_threads: 1
work_dir: .state/work
report_dir: reports/my_so101
