# A directory of MCAP bags (one demonstration each) and the topic map that reads them.
#   python -m flows.run --config examples/mcap_bag.yaml
# The example bags come from the simulator (any ROS 2 / JSON / protobuf MCAP works the same):
#   csdw simulate cable_insertion --episodes 10 --out data/example_bags
# which also writes data/example_bags/topics.yaml (see csdw_core/ARCHITECTURE.md, "Topic map").
# No eval_task: no rollouts, so the last 20% of episodes are held out from training and the
# report compares the settings on them (offline evaluation).
source:
  kind: mcap
  name: example_bags
  paths: ["data/example_bags/*.mcap"]
  topic_map: data/example_bags/topics.yaml
  fps: 30
  task_text: insert the cable
train:
  settings: [state, command, hybrid, csdw]
  seeds: [0]
  steps: 2000
  batch_size: 64
  num_threads: 1
work_dir: .state/work
report_dir: reports/example_bags
