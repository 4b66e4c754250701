"""Flow-matching action-chunk policy, the eq. 7 weighted loss, the trainer and LeRobot interop.

Public API:

* :class:`~csdw_core.policy.configuration.PolicyConfig`, :class:`~csdw_core.policy.configuration.TrainConfig`
* :class:`~csdw_core.policy.modeling.FlowMatchingPolicy` (``compute_loss -> (B, H)``, ``sample_actions``),
  :class:`~csdw_core.policy.modeling.RecedingHorizonController`
* :func:`~csdw_core.policy.loss.weighted_flow_loss` (eq. 7)
* :class:`~csdw_core.policy.data.TrainingSet`, :func:`~csdw_core.policy.data.load_training_set`
* :func:`~csdw_core.policy.trainer.train`, :func:`~csdw_core.policy.trainer.fit` -> ``TrainResult``
* :func:`~csdw_core.policy.checkpoint.load_policy`, :func:`~csdw_core.policy.checkpoint.save_policy`
* :class:`~csdw_core.policy.lerobot_weighter.CSDWSampleWeighter` (imports lerobot; import it directly)
* :mod:`csdw_core.policy.lerobot_policy`: the policy as the LeRobot plugin ``csdw_flow``
  (config / modeling / processor, :func:`~csdw_core.policy.lerobot_policy.convert.export_lerobot_policy`
  for a run's ``policy/``; imports lerobot)
* :func:`~csdw_core.policy.images.resize_frames`: the one camera-frame rule of training and rollouts
"""
