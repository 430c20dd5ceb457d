# Success rates per task and method over the evaluation, with 95% Wilson score intervals
# (z = 1.96, z^2 = 3.8416; the same interval core/common/stats.h computes for the reports).
# Errors (a service failed) are not episodes of the policy and count in neither.
groups:
  - name: flare-success
    rules:
      - record: flare:episodes:sum
        expr: sum by (task, method) (flare_orchestrator_episodes_total{outcome=~"success|failure"})
      - record: flare:successes:sum
        # A method with no success yet has no outcome="success" series: count it as 0.
        expr: >-
          sum by (task, method) (flare_orchestrator_episodes_total{outcome="success"})
          or (0 * flare:episodes:sum)
      - record: flare:success_rate:ratio
        expr: flare:successes:sum / (flare:episodes:sum > 0)
      - record: flare:success_rate:wilson_lower95
        expr: >-
          clamp_min((flare:success_rate:ratio + 3.8416 / (2 * flare:episodes:sum)
           - 1.96 * sqrt(flare:success_rate:ratio * (1 - flare:success_rate:ratio) / flare:episodes:sum
                         + 3.8416 / (4 * flare:episodes:sum ^ 2)))
          / (1 + 3.8416 / flare:episodes:sum), 0)
      - record: flare:success_rate:wilson_upper95
        expr: >-
          clamp_max((flare:success_rate:ratio + 3.8416 / (2 * flare:episodes:sum)
           + 1.96 * sqrt(flare:success_rate:ratio * (1 - flare:success_rate:ratio) / flare:episodes:sum
                         + 3.8416 / (4 * flare:episodes:sum ^ 2)))
          / (1 + 3.8416 / flare:episodes:sum), 1)
      - record: flare:episodes_per_minute:rate1m
        expr: 60 * sum by (task, method) (rate(flare_orchestrator_episodes_total[1m]))
