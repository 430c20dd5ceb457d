# promtool test rules deploy/prometheus/tests/rules_test.yml: the recording rules reproduce the
# Wilson intervals of core/common/stats.cc, and each alert fires when it should and only then.
rule_files:
  - ../rules/recording.yml
  - ../rules/alerts.yml
evaluation_interval: 4m
tests:
  # 8 of 10 retry episodes succeeded (an error episode does not count); base has no success yet.
  - interval: 15s
    input_series:
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="retry",outcome="success"}'
        values: '8x40'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="retry",outcome="failure"}'
        values: '2x40'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="retry",outcome="error"}'
        values: '3x40'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="base",outcome="failure"}'
        values: '4x40'
    promql_expr_test:
      - expr: flare:success_rate:ratio
        eval_time: 8m
        exp_samples:
          - labels: 'flare:success_rate:ratio{task="coffee_d0",method="retry"}'
            value: 0.8
          - labels: 'flare:success_rate:ratio{task="coffee_d0",method="base"}'
            value: 0
      - expr: round(flare:success_rate:wilson_lower95, 0.000001)
        eval_time: 8m
        exp_samples:
          - labels: '{task="coffee_d0",method="retry"}'
            value: 0.490157
          - labels: '{task="coffee_d0",method="base"}'
            value: 0
      - expr: round(flare:success_rate:wilson_upper95, 0.000001)
        eval_time: 8m
        exp_samples:
          - labels: '{task="coffee_d0",method="retry"}'
            value: 0.943319
          - labels: '{task="coffee_d0",method="base"}'
            value: 0.4899
    alert_rule_test:
      - alertname: FlareSuccessRateBelowLastRun
        eval_time: 8m
        exp_alerts: []

  # Yesterday's run: retry 18/20 (interval 0.699..0.972), oracle 10/20. Today's: retry 5/12, oracle
  # 6/12. Only retry fell below its last interval.
  - interval: 4m
    input_series:
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="retry",outcome="success"}'
        values: '18x360 5x360'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="retry",outcome="failure"}'
        values: '2x360 7x360'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="oracle",outcome="success"}'
        values: '10x360 6x360'
      - series: 'flare_orchestrator_episodes_total{task="coffee_d0",method="oracle",outcome="failure"}'
        values: '10x360 6x360'
    alert_rule_test:
      - alertname: FlareSuccessRateBelowLastRun
        eval_time: 47h
        exp_alerts:
          - exp_labels:
              severity: ticket
              task: coffee_d0
              method: retry
            exp_annotations:
              summary: "retry on coffee_d0: success rate 41.67% is below the last run's interval"
              description: "The success rate fell below the lower end of the previous run's 95% Wilson interval."

  # A scrape target down for 8 minutes pages; one that is up does not.
  - interval: 15s
    input_series:
      - series: 'up{job="flare-sim",instance="sim-1:9101"}'
        values: '0x40'
      - series: 'up{job="flare-policy",instance="policy:9102"}'
        values: '1x40'
    alert_rule_test:
      - alertname: FlareServiceDown
        eval_time: 8m
        exp_alerts:
          - exp_labels:
              severity: page
              job: flare-sim
              instance: sim-1:9101
            exp_annotations:
              summary: "flare-sim at sim-1:9101 is down"
              description: "Prometheus has not scraped sim-1:9101 for a minute."
