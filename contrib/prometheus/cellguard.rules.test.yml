# Unit tests of cellguard.rules.yml: `promtool test rules cellguard.rules.test.yml`.
# Each alert is shown both firing (after its `for:`) and not firing on healthy series, so a
# rule that can never fire, or always fires, fails here.
rule_files:
  - cellguard.rules.yml
evaluation_interval: 10s

tests:
  - name: held stopped, config reload and camera, per cell
    interval: 10s
    input_series:
      - series: 'cellguard_build_info{job="cellguard",instance="a:9100",cell="press-1",version="0.2.0",git_commit="x"}'
        values: '1x120'
      - series: 'cellguard_build_info{job="cellguard",instance="b:9100",cell="press-2",version="0.2.0",git_commit="x"}'
        values: '1x120'
      # cell a sits in pose_stop for 20 minutes; cell b is in normal.
      - series: 'cellguard_state{job="cellguard",instance="a:9100",state="pose_stop"}'
        values: '1x120'
      - series: 'cellguard_state{job="cellguard",instance="a:9100",state="normal"}'
        values: '0x120'
      - series: 'cellguard_state{job="cellguard",instance="b:9100",state="pose_stop"}'
        values: '0x120'
      - series: 'cellguard_state{job="cellguard",instance="b:9100",state="normal"}'
        values: '1x120'
      # a rejected reload on b at 5 min, fixed at 10 min.
      - series: 'cellguard_config_last_reload_successful{job="cellguard",instance="a:9100"}'
        values: '1x120'
      - series: 'cellguard_config_last_reload_successful{job="cellguard",instance="b:9100"}'
        values: '1x30 0x30 1x60'
      # cam0 of a is fresh, cam1 of a goes stale after 1 minute, cam0 of b never sent (NaN).
      - series: 'cellguard_camera_frame_age_seconds{job="cellguard",instance="a:9100",camera="cam0"}'
        values: '0.03x120'
      - series: 'cellguard_camera_frame_age_seconds{job="cellguard",instance="a:9100",camera="cam1"}'
        values: '0.03x6 2x114'
      - series: 'cellguard_camera_frame_age_seconds{job="cellguard",instance="b:9100",camera="cam0"}'
        values: 'NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN NaN'
    alert_rule_test:
      - eval_time: 9m
        alertname: CellguardHeldStoppedTooLong
        exp_alerts: []
      - eval_time: 11m
        alertname: CellguardHeldStoppedTooLong
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "a:9100", cell: press-1}
            exp_annotations:
              summary: "cell press-1: robot held stopped by cellguard for more than 10 minutes"
      - eval_time: 4m
        alertname: CellguardConfigReloadFailed
        exp_alerts: []
      - eval_time: 7m
        alertname: CellguardConfigReloadFailed
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "b:9100", cell: press-2}
            exp_annotations:
              summary: "cell press-2: config reload rejected; the previous config is still running"
      - eval_time: 12m
        alertname: CellguardConfigReloadFailed
        exp_alerts: []
      - eval_time: 30s
        alertname: CellguardCameraStale
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "b:9100", cell: press-2, camera: cam0}
            exp_annotations:
              summary: "cell press-2: camera cam0 stale (age above timeout, or no frame yet)"
      - eval_time: 2m
        alertname: CellguardCameraStale
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "a:9100", cell: press-1, camera: cam1}
            exp_annotations:
              summary: "cell press-1: camera cam1 stale (age above timeout, or no frame yet)"
          - exp_labels: {severity: warning, job: cellguard, instance: "b:9100", cell: press-2, camera: cam0}
            exp_annotations:
              summary: "cell press-2: camera cam0 stale (age above timeout, or no frame yet)"

  - name: decision latency above budget
    interval: 1m
    input_series:
      # 1000 decisions a minute. Instance a: 5 of them above 2 ms (0.5 %, fine). Instance b:
      # 50 above (5 %) from minute 10.
      - series: 'cellguard_decision_latency_seconds_count{job="cellguard",instance="a:9100"}'
        values: '0+1000x40'
      - series: 'cellguard_decision_latency_seconds_bucket{job="cellguard",instance="a:9100",le="0.002"}'
        values: '0+995x40'
      - series: 'cellguard_decision_latency_seconds_count{job="cellguard",instance="b:9100"}'
        values: '0+1000x40'
      - series: 'cellguard_decision_latency_seconds_bucket{job="cellguard",instance="b:9100",le="0.002"}'
        values: '0+1000x10 10000+950x30'
    alert_rule_test:
      - eval_time: 14m
        alertname: CellguardDecisionLatencyHigh
        exp_alerts: []
      - eval_time: 30m
        alertname: CellguardDecisionLatencyHigh
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "b:9100"}
            exp_annotations:
              summary: "b:9100: more than 1 % of decisions slower than the 2 ms budget"

  - name: stop not effective, resets, recordings, down, stops
    interval: 1m
    input_series:
      - series: 'cellguard_stops_total{job="cellguard",instance="a:9100",cause="person_in_stop_zone"}'
        values: '0+2x60'
      - series: 'cellguard_stops_total{job="cellguard",instance="a:9100",cause="stop_not_effective"}'
        values: '0x20 1x40'
      - series: 'cellguard_http_reset_requests_total{job="cellguard",instance="a:9100",result="queued"}'
        values: '0+1x60'
      - series: 'cellguard_http_reset_requests_total{job="cellguard",instance="b:9100",result="queued"}'
        values: '0x60'
      - series: 'cellguard_http_reset_requests_total{job="cellguard",instance="b:9100",result="unauthorized"}'
        values: '0+5x60'
      - series: 'cellguard_recordings_written_total{job="cellguard",instance="a:9100"}'
        values: '0x30 1x30'
      - series: 'up{job="cellguard",instance="a:9100"}'
        values: '1x60'
      - series: 'up{job="cellguard",instance="b:9100"}'
        values: '1x10 0x50'
    alert_rule_test:
      - eval_time: 19m
        alertname: CellguardStopNotEffective
        exp_alerts: []
      - eval_time: 22m
        alertname: CellguardStopNotEffective
        exp_alerts:
          - exp_labels: {severity: critical, job: cellguard, instance: "a:9100"}
            exp_annotations:
              summary: "a:9100: a protective stop did not take effect on the robot"
      - eval_time: 9m
        alertname: CellguardRepeatedResets
        exp_alerts: []
      - eval_time: 40m
        alertname: CellguardRepeatedResets
        exp_alerts:
          - exp_labels: {severity: warning, job: cellguard, instance: "a:9100"}
            exp_annotations:
              summary: "a:9100: 40 resets in the last hour"
      - eval_time: 20m
        alertname: CellguardRecordingsWritten
        exp_alerts: []
      - eval_time: 35m
        alertname: CellguardRecordingsWritten
        exp_alerts:
          - exp_labels: {severity: info, job: cellguard, instance: "a:9100"}
            exp_annotations:
              summary: "a:9100: 1 flight recording(s) written in 15 minutes"
      - eval_time: 5m
        alertname: CellguardDown
        exp_alerts: []
      - eval_time: 12m
        alertname: CellguardDown
        exp_alerts:
          - exp_labels: {severity: critical, job: cellguard, instance: "b:9100"}
            exp_annotations:
              summary: "cellguard on b:9100 is not scraped; the robot is held by its RTDE watchdog"
      - eval_time: 10m
        alertname: CellguardFrequentStops
        exp_alerts: []
      - eval_time: 59m
        alertname: CellguardFrequentStops
        exp_alerts:
          - exp_labels: {severity: info, job: cellguard, instance: "a:9100"}
            exp_annotations:
              summary: "a:9100: many stops; check the zone sizes and the cell layout"

  - name: reaction time above the configured T_r
    interval: 10s
    input_series:
      - series: 'cellguard_build_info{job="cellguard",instance="a:9100",cell="press-1",version="0.2.0",git_commit="x"}'
        values: '1x60'
      - series: 'cellguard_build_info{job="cellguard",instance="b:9100",cell="press-2",version="0.2.0",git_commit="x"}'
        values: '1x60'
      # a exceeds from 2 min to 6 min; b blips for 30 s (shorter than the rule's 1 min).
      - series: 'cellguard_reaction_time_exceeded{job="cellguard",instance="a:9100"}'
        values: '0x11 1x24 0x24'
      - series: 'cellguard_reaction_time_exceeded{job="cellguard",instance="b:9100"}'
        values: '0x5 1x2 0x52'
    alert_rule_test:
      - eval_time: 1m30s
        alertname: CellguardReactionTimeExceeded
        exp_alerts: []
      - eval_time: 2m30s
        alertname: CellguardReactionTimeExceeded
        exp_alerts: []
      - eval_time: 4m
        alertname: CellguardReactionTimeExceeded
        exp_alerts:
          - exp_labels: {severity: critical, job: cellguard, instance: "a:9100", cell: press-1}
            exp_annotations:
              summary: "cell press-1: configured reaction_time_ms is below the measured p99 reaction time"
      - eval_time: 8m
        alertname: CellguardReactionTimeExceeded
        exp_alerts: []
