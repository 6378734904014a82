# Prometheus alerting rules for cellguard (docs/operations.md, "Monitoring").
# One Prometheus scrapes every cell; each alert carries the cell's instance, and the
# `cellguard:cell` recording rule joins in the `cell` label from cellguard_build_info so alerts
# and dashboards name the cell, not the address.
# Checked in CI with `promtool check rules` and unit-tested with `promtool test rules
# cellguard.rules.test.yml` (tests/suites.d/50-monitoring.sh).
groups:
  - name: cellguard
    rules:
      - alert: CellguardDown
        expr: up{job="cellguard"} == 0
        for: 30s
        labels: {severity: critical}
        annotations:
          summary: "cellguard on {{ $labels.instance }} is not scraped; the robot is held by its RTDE watchdog"

      - alert: CellguardHeldStoppedTooLong
        # cellguard itself holds the robot (monitored_stop, pose_stop or fault) for 10 minutes:
        # a person left in the cell, a latched pose stop nobody acknowledged, or a fault.
        expr: |
          (max by (instance, job) (cellguard_state{state=~"monitored_stop|pose_stop|fault"}) == 1)
            * on (instance, job) group_left (cell) cellguard_build_info
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "cell {{ $labels.cell }}: robot held stopped by cellguard for more than 10 minutes"

      - alert: CellguardCameraStale
        # Older than the 150 ms default camera timeout, or no frame yet (NaN != NaN).
        expr: |
          (cellguard_camera_frame_age_seconds > 0.15
            or cellguard_camera_frame_age_seconds != cellguard_camera_frame_age_seconds)
            * on (instance, job) group_left (cell) cellguard_build_info
        for: 10s
        labels: {severity: warning}
        annotations:
          summary: "cell {{ $labels.cell }}: camera {{ $labels.camera }} stale (age above timeout, or no frame yet)"

      - alert: CellguardConfigReloadFailed
        expr: cellguard_config_last_reload_successful * on (instance, job) group_left (cell) cellguard_build_info == 0
        for: 1m
        labels: {severity: warning}
        annotations:
          summary: "cell {{ $labels.cell }}: config reload rejected; the previous config is still running"

      - alert: CellguardDecisionLatencyHigh
        # p99 budget is 2 ms; 2 ms is a bucket boundary, so the share above it is exact.
        expr: |
          (1 - (rate(cellguard_decision_latency_seconds_bucket{le="0.002"}[5m])
                / ignoring (le) rate(cellguard_decision_latency_seconds_count[5m]))) > 0.01
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }}: more than 1 % of decisions slower than the 2 ms budget"

      - alert: CellguardReactionTimeExceeded
        # The ISO law's configured reaction_time_ms (T_r) is below cellguard's own measured p99
        # of capture -> command written over the last minute: the protective separation
        # distance is computed with a T_r the cell does not achieve. The robot keeps running,
        # so someone must raise reaction_time_ms or find the slow part (camera, host, network).
        expr: |
          (max by (instance, job) (cellguard_reaction_time_exceeded) == 1)
            * on (instance, job) group_left (cell) cellguard_build_info
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "cell {{ $labels.cell }}: configured reaction_time_ms is below the measured p99 reaction time"

      - alert: CellguardStopNotEffective
        # The robot kept moving after cellguard commanded a stop (closed-loop check): escalated,
        # needs a person at the cell now.
        expr: |
          sum by (instance, job) (increase(cellguard_stops_total{cause="stop_not_effective"}[5m])) > 0
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.instance }}: a protective stop did not take effect on the robot"

      - alert: CellguardRepeatedResets
        # More than 10 operator resets in an hour: someone keeps acknowledging instead of
        # fixing the cause, or a reset source misbehaves.
        expr: sum by (instance, job) (increase(cellguard_http_reset_requests_total{result="queued"}[1h])) > 10
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }}: {{ $value | humanize }} resets in the last hour"

      - alert: CellguardRecordingsWritten
        # Every recording is a stop or a fault worth a look (`cellguard replay FILE`).
        expr: increase(cellguard_recordings_written_total[15m]) > 0
        labels: {severity: info}
        annotations:
          summary: "{{ $labels.instance }}: {{ $value | humanize }} flight recording(s) written in 15 minutes"

      - alert: CellguardRobotDisconnected
        expr: cellguard_robot_connected == 0
        for: 10s
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.instance }}: robot link down"

      - alert: CellguardFrequentStops
        expr: sum by (instance, job) (increase(cellguard_stops_total[1h])) > 30
        labels: {severity: info}
        annotations:
          summary: "{{ $labels.instance }}: many stops; check the zone sizes and the cell layout"
