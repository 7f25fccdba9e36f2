# Prometheus alerting rules for a coma-dist cluster (docs/metrics.md, "Alerts").
# Mounted by docker/docker-compose.yml at /etc/prometheus/alerts.yml and listed under rule_files in
# docker/prometheus.yml; the job names are that file's (coma-learner, coma-worker), and docker/k8s/prometheus-scrape.yml's.
# promtool check rules docker/alerts.yml; promtool test rules docker/alerts_test.yml
groups:
  - name: coma-learner
    rules:
      - alert: ComaLearnerDown
        expr: up{job="coma-learner"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "coma-learner {{ $labels.instance }} is down"
          description: >-
            Prometheus has failed to scrape the learner's /metrics for 2 minutes. Workers keep
            reconnecting on their own; with `--resume auto` and a restart policy the learner continues
            from its last checkpoint. Check the container's logs and exit code.

      - alert: ComaLearnerAbsent
        expr: absent(up{job="coma-learner"})
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "no coma-learner target is being scraped"
          description: >-
            There is no `coma-learner` scrape target at all (the learner's service or DNS name is gone,
            or the Prometheus configuration lost the job), so no other learner alert can fire.

      - alert: ComaNoEpisodesTrained
        expr: |
          rate(coma_learner_episodes_trained_total[5m]) == 0
          and on (job, instance) up{job="coma-learner"} == 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "coma-learner {{ $labels.instance }} has trained no episode for 15 minutes"
          description: >-
            The learner is up but its training has stopped: no worker is connected, every worker is
            refused or held back, or the learner waits on a final evaluation no worker answers. See
            coma_learner_workers_connected, coma_learner_workers_refused_total and the learner's log.

      - alert: ComaStaleDropsHigh
        expr: |
          sum by (job, instance) (rate(coma_learner_episodes_dropped_total{reason="stale"}[10m]))
            / sum by (job, instance) (rate(coma_learner_episodes_received_total[10m]))
          > 0.2
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "{{ $value | humanizePercentage }} of received episodes are dropped as stale"
          description: >-
            More than 20% of the episodes the workers send lag more than cluster.max_policy_lag
            versions when the learner gets to them: the learner is too slow for the workers (see the
            busy fraction), or the lag bound is too tight. Their simulation is wasted.

      - alert: ComaCheckpointTooOld
        expr: |
          time() - coma_learner_checkpoint_last_success_timestamp_seconds > 1800
          and on (job, instance) time() - process_start_time_seconds{job="coma-learner"} > 1800
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "coma-learner {{ $labels.instance }} has no checkpoint newer than 30 minutes"
          description: >-
            The newest good checkpoint is older than 30 minutes (or there is none, 30 minutes after the
            learner started). A crash now loses that much training. Either writes fail (see
            ComaCheckpointWritesFailing) or logging.checkpoint_interval (env steps) is too far apart for
            the training rate; tune the threshold to your interval.

      - alert: ComaCheckpointWritesFailing
        expr: sum by (job, instance, reason) (increase(coma_learner_checkpoint_failures_total[15m])) > 0
        labels:
          severity: critical
        annotations:
          summary: "coma-learner {{ $labels.instance }} failed to write a checkpoint ({{ $labels.reason }})"
          description: >-
            A checkpoint was not written in the last 15 minutes (reason io: the OS refused the write,
            for example a full disk or a read-only volume; nonfinite: the learner's state held non-finite
            values). Training goes on and the previous checkpoint is kept; the learner's stderr names
            the path and the error.

      - alert: ComaFewerWorkersThanExpected
        expr: |
          coma_learner_workers_connected < coma_learner_workers_expected
          and coma_learner_workers_expected > 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $value }} workers connected, fewer than cluster.expected_workers"
          description: >-
            Fewer workers hold a live session than the operator expects (cluster.expected_workers).
            Look for crashed or refused workers (coma_learner_workers_refused_total,
            coma_learner_auth_failures_total) and at the workers' own logs.

      - alert: ComaAuthFailures
        expr: sum by (job, instance, reason) (increase(coma_learner_auth_failures_total[5m])) > 0
        labels:
          severity: warning
        annotations:
          summary: "CURVE handshakes refused by coma-learner ({{ $labels.reason }})"
          description: >-
            Peers failed the CURVE handshake in the last 5 minutes: unknown_key (a client key not on the
            allow-list; the learner's log names it), plaintext (a worker without keys), wrong_server_key
            (a worker with another server key). A misconfigured worker, or someone probing the ports.

      - alert: ComaNonFiniteSkips
        expr: increase(coma_learner_nonfinite_skips_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "coma-learner {{ $labels.instance }} skipped updates for non-finite values"
          description: >-
            {{ $value }} critic or actor steps were skipped in the last 15 minutes because a target,
            loss or gradient was not finite. learner.max_nonfinite_updates consecutive skips stop the
            run; check rewards, inputs and learning rates (coma_learner_critic_loss, *_grad_norm).

  - name: coma-worker
    rules:
      - alert: ComaWorkerDown
        expr: up{job="coma-worker"} == 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "coma-worker {{ $labels.instance }} is down"
          description: >-
            Prometheus has failed to scrape this worker's /metrics for 5 minutes. The learner declares
            it dead after its missed heartbeats and trains with the others.
