# promtool unit tests of docker/alerts.yml: each alert fires on a synthetic failing series and stays
# quiet on a healthy cluster. Run: promtool test rules docker/alerts_test.yml (tests/docker/test_alerts.py).
rule_files:
- alerts.yml
evaluation_interval: 1m
tests:
- name: a healthy cluster raises no alert
  interval: 1m
  input_series:
  - series: up{job="coma-learner",instance="learner:9100"}
    values: 1x60
  - series: up{job="coma-worker",instance="10.0.0.5:9101"}
    values: 1x60
  - series: process_start_time_seconds{job="coma-learner",instance="learner:9100"}
    values: '0x60'
  - series: coma_learner_episodes_trained_total{job="coma-learner",instance="learner:9100"}
    values: 0+10x60
  - series: coma_learner_episodes_received_total{job="coma-learner",instance="learner:9100"}
    values: 0+12x60
  - series: coma_learner_episodes_dropped_total{job="coma-learner",instance="learner:9100",reason="stale"}
    values: 0+1x60
  - series: coma_learner_checkpoint_last_success_timestamp_seconds{job="coma-learner",instance="learner:9100"}
    values: 0x9 600x9 1200x9 1800x9 2400x9 3000x9
  - series: coma_learner_checkpoint_failures_total{job="coma-learner",instance="learner:9100",reason="io"}
    values: '0x60'
  - series: coma_learner_checkpoint_failures_total{job="coma-learner",instance="learner:9100",reason="nonfinite"}
    values: '0x60'
  - series: coma_learner_workers_connected{job="coma-learner",instance="learner:9100"}
    values: 4x60
  - series: coma_learner_workers_expected{job="coma-learner",instance="learner:9100"}
    values: 4x60
  - series: coma_learner_auth_failures_total{job="coma-learner",instance="learner:9100",reason="unknown_key"}
    values: '0x60'
  - series: coma_learner_nonfinite_skips_total{job="coma-learner",instance="learner:9100"}
    values: '0x60'
  alert_rule_test:
  - eval_time: 40m
    alertname: ComaLearnerDown
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaLearnerAbsent
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaNoEpisodesTrained
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaStaleDropsHigh
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaCheckpointTooOld
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaCheckpointWritesFailing
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaFewerWorkersThanExpected
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaAuthFailures
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaNonFiniteSkips
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaWorkerDown
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaLearnerDown
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaLearnerAbsent
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaNoEpisodesTrained
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaStaleDropsHigh
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaCheckpointTooOld
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaCheckpointWritesFailing
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaFewerWorkersThanExpected
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaAuthFailures
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaNonFiniteSkips
    exp_alerts: []
  - eval_time: 59m
    alertname: ComaWorkerDown
    exp_alerts: []
- name: learner down for 2 minutes
  interval: 1m
  input_series:
  - series: up{job="coma-learner",instance="learner:9100"}
    values: 1 1 0x10
  alert_rule_test:
  - eval_time: 3m
    alertname: ComaLearnerDown
    exp_alerts: []
  - eval_time: 5m
    alertname: ComaLearnerDown
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: critical
      exp_annotations:
        summary: coma-learner learner:9100 is down
        description: Prometheus has failed to scrape the learner's /metrics for 2 minutes. Workers keep reconnecting
          on their own; with `--resume auto` and a restart policy the learner continues from its last checkpoint.
          Check the container's logs and exit code.
- name: no learner target at all
  interval: 1m
  input_series:
  - series: up{job="coma-worker",instance="10.0.0.5:9101"}
    values: 1x10
  alert_rule_test:
  - eval_time: 1m
    alertname: ComaLearnerAbsent
    exp_alerts: []
  - eval_time: 3m
    alertname: ComaLearnerAbsent
    exp_alerts:
    - exp_labels:
        job: coma-learner
        severity: critical
      exp_annotations:
        summary: no coma-learner target is being scraped
        description: There is no `coma-learner` scrape target at all (the learner's service or DNS name is gone,
          or the Prometheus configuration lost the job), so no other learner alert can fire.
- name: training stops while the learner is up (and not while it is down)
  interval: 1m
  input_series:
  - series: up{job="coma-learner",instance="learner:9100"}
    values: 1x40
  - series: coma_learner_episodes_trained_total{job="coma-learner",instance="learner:9100"}
    values: 0+10x10 100x30
  - series: up{job="coma-learner",instance="learner-b:9100"}
    values: 1x10 0x30
  - series: coma_learner_episodes_trained_total{job="coma-learner",instance="learner-b:9100"}
    values: 0+10x10 100x30
  alert_rule_test:
  - eval_time: 20m
    alertname: ComaNoEpisodesTrained
    exp_alerts: []
  - eval_time: 30m
    alertname: ComaNoEpisodesTrained
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner:9100 has trained no episode for 15 minutes
        description: 'The learner is up but its training has stopped: no worker is connected, every worker is refused
          or held back, or the learner waits on a final evaluation no worker answers. See coma_learner_workers_connected,
          coma_learner_workers_refused_total and the learner''s log.'
- name: half the episodes dropped as stale
  interval: 1m
  input_series:
  - series: coma_learner_episodes_received_total{job="coma-learner",instance="learner:9100"}
    values: 0+10x40
  - series: coma_learner_episodes_dropped_total{job="coma-learner",instance="learner:9100",reason="stale"}
    values: 0+5x40
  alert_rule_test:
  - eval_time: 5m
    alertname: ComaStaleDropsHigh
    exp_alerts: []
  - eval_time: 30m
    alertname: ComaStaleDropsHigh
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: 50% of received episodes are dropped as stale
        description: 'More than 20% of the episodes the workers send lag more than cluster.max_policy_lag versions
          when the learner gets to them: the learner is too slow for the workers (see the busy fraction), or the
          lag bound is too tight. Their simulation is wasted.'
- name: 'checkpoints too old: stopped, never written, and not right after a resume'
  interval: 1m
  input_series:
  - series: coma_learner_checkpoint_last_success_timestamp_seconds{job="coma-learner",instance="learner:9100"}
    values: 60x60
  - series: process_start_time_seconds{job="coma-learner",instance="learner:9100"}
    values: '0x60'
  - series: coma_learner_checkpoint_last_success_timestamp_seconds{job="coma-learner",instance="learner-b:9100"}
    values: '0x60'
  - series: process_start_time_seconds{job="coma-learner",instance="learner-b:9100"}
    values: '0x60'
  - series: coma_learner_checkpoint_last_success_timestamp_seconds{job="coma-learner",instance="learner-c:9100"}
    values: '0x60'
  - series: process_start_time_seconds{job="coma-learner",instance="learner-c:9100"}
    values: 1200x60
  alert_rule_test:
  - eval_time: 35m
    alertname: ComaCheckpointTooOld
    exp_alerts: []
  - eval_time: 40m
    alertname: ComaCheckpointTooOld
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner:9100 has no checkpoint newer than 30 minutes
        description: The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
          learner started). A crash now loses that much training. Either writes fail (see ComaCheckpointWritesFailing)
          or logging.checkpoint_interval (env steps) is too far apart for the training rate; tune the threshold
          to your interval.
    - exp_labels:
        job: coma-learner
        instance: learner-b:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner-b:9100 has no checkpoint newer than 30 minutes
        description: The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
          learner started). A crash now loses that much training. Either writes fail (see ComaCheckpointWritesFailing)
          or logging.checkpoint_interval (env steps) is too far apart for the training rate; tune the threshold
          to your interval.
  - eval_time: 59m
    alertname: ComaCheckpointTooOld
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner:9100 has no checkpoint newer than 30 minutes
        description: The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
          learner started). A crash now loses that much training. Either writes fail (see ComaCheckpointWritesFailing)
          or logging.checkpoint_interval (env steps) is too far apart for the training rate; tune the threshold
          to your interval.
    - exp_labels:
        job: coma-learner
        instance: learner-b:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner-b:9100 has no checkpoint newer than 30 minutes
        description: The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
          learner started). A crash now loses that much training. Either writes fail (see ComaCheckpointWritesFailing)
          or logging.checkpoint_interval (env steps) is too far apart for the training rate; tune the threshold
          to your interval.
    - exp_labels:
        job: coma-learner
        instance: learner-c:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner-c:9100 has no checkpoint newer than 30 minutes
        description: The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
          learner started). A crash now loses that much training. Either writes fail (see ComaCheckpointWritesFailing)
          or logging.checkpoint_interval (env steps) is too far apart for the training rate; tune the threshold
          to your interval.
- name: a checkpoint write failed
  interval: 1m
  input_series:
  - series: coma_learner_checkpoint_failures_total{job="coma-learner",instance="learner:9100",reason="io"}
    values: 0x5 1x30
  - series: coma_learner_checkpoint_failures_total{job="coma-learner",instance="learner:9100",reason="nonfinite"}
    values: '0x35'
  alert_rule_test:
  - eval_time: 4m
    alertname: ComaCheckpointWritesFailing
    exp_alerts: []
  - eval_time: 10m
    alertname: ComaCheckpointWritesFailing
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        reason: io
        severity: critical
      exp_annotations:
        summary: coma-learner learner:9100 failed to write a checkpoint (io)
        description: 'A checkpoint was not written in the last 15 minutes (reason io: the OS refused the write,
          for example a full disk or a read-only volume; nonfinite: the learner''s state held non-finite values).
          Training goes on and the previous checkpoint is kept; the learner''s stderr names the path and the error.'
  - eval_time: 30m
    alertname: ComaCheckpointWritesFailing
    exp_alerts: []
- name: 'a worker short of the expected four (none expected: no alert)'
  interval: 1m
  input_series:
  - series: coma_learner_workers_connected{job="coma-learner",instance="learner:9100"}
    values: 4x5 3x20
  - series: coma_learner_workers_expected{job="coma-learner",instance="learner:9100"}
    values: 4x25
  - series: coma_learner_workers_connected{job="coma-learner",instance="learner-b:9100"}
    values: '0x25'
  - series: coma_learner_workers_expected{job="coma-learner",instance="learner-b:9100"}
    values: '0x25'
  alert_rule_test:
  - eval_time: 8m
    alertname: ComaFewerWorkersThanExpected
    exp_alerts: []
  - eval_time: 12m
    alertname: ComaFewerWorkersThanExpected
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: 3 workers connected, fewer than cluster.expected_workers
        description: Fewer workers hold a live session than the operator expects (cluster.expected_workers). Look
          for crashed or refused workers (coma_learner_workers_refused_total, coma_learner_auth_failures_total)
          and at the workers' own logs.
- name: refused CURVE handshakes
  interval: 1m
  input_series:
  - series: coma_learner_auth_failures_total{job="coma-learner",instance="learner:9100",reason="unknown_key"}
    values: 0x3 1 2 3x20
  - series: coma_learner_auth_failures_total{job="coma-learner",instance="learner:9100",reason="plaintext"}
    values: '0x25'
  alert_rule_test:
  - eval_time: 2m
    alertname: ComaAuthFailures
    exp_alerts: []
  - eval_time: 6m
    alertname: ComaAuthFailures
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        reason: unknown_key
        severity: warning
      exp_annotations:
        summary: CURVE handshakes refused by coma-learner (unknown_key)
        description: 'Peers failed the CURVE handshake in the last 5 minutes: unknown_key (a client key not on the
          allow-list; the learner''s log names it), plaintext (a worker without keys), wrong_server_key (a worker
          with another server key). A misconfigured worker, or someone probing the ports.'
  - eval_time: 20m
    alertname: ComaAuthFailures
    exp_alerts: []
- name: non-finite skips
  interval: 1m
  input_series:
  - series: coma_learner_nonfinite_skips_total{job="coma-learner",instance="learner:9100"}
    values: 0x3 2x30
  alert_rule_test:
  - eval_time: 2m
    alertname: ComaNonFiniteSkips
    exp_alerts: []
  - eval_time: 9m
    alertname: ComaNonFiniteSkips
    exp_alerts:
    - exp_labels:
        job: coma-learner
        instance: learner:9100
        severity: warning
      exp_annotations:
        summary: coma-learner learner:9100 skipped updates for non-finite values
        description: 2 critic or actor steps were skipped in the last 15 minutes because a target, loss or gradient
          was not finite. learner.max_nonfinite_updates consecutive skips stop the run; check rewards, inputs and
          learning rates (coma_learner_critic_loss, *_grad_norm).
  - eval_time: 30m
    alertname: ComaNonFiniteSkips
    exp_alerts: []
- name: a worker down for 5 minutes
  interval: 1m
  input_series:
  - series: up{job="coma-worker",instance="10.0.0.5:9101"}
    values: 1 0x10
  alert_rule_test:
  - eval_time: 4m
    alertname: ComaWorkerDown
    exp_alerts: []
  - eval_time: 7m
    alertname: ComaWorkerDown
    exp_alerts:
    - exp_labels:
        job: coma-worker
        instance: 10.0.0.5:9101
        severity: warning
      exp_annotations:
        summary: coma-worker 10.0.0.5:9101 is down
        description: Prometheus has failed to scrape this worker's /metrics for 5 minutes. The learner declares
          it dead after its missed heartbeats and trains with the others.
