# A LeRobot dataset by its Hugging Face repo_id. With `root` unset it is read from
# LeRobot's cache ($HF_LEROBOT_HOME/<repo_id>) or the Hugging Face hub cache, and downloaded
# into the latter when the machine is online. HF_HUB_OFFLINE=1 (the tests' default) reads the
# caches only and fails with a message naming the repo_id when the dataset is not there.
#   python -m flows.run --config examples/lerobot_hub.yaml
# Replace repo_id by your own recording; it must hold commands (`action`) and states.
source:
  kind: lerobot
  name: so101_hub
  repo_id: lerobot/svla_so101_pickplace
  # revision: main
  command_key: action
  state_key: observation.state
train:
  settings: [state, command, hybrid, csdw]
  seeds: [0]
  steps: 2000
  batch_size: 64
  num_threads: 1
work_dir: .state/work
report_dir: reports/so101_hub
