groups:
  - name: flare-alerts
    rules:
      - alert: FlareServiceDown
        expr: up{job=~"flare-.*"} == 0
        for: 1m
        labels:
          severity: page
        annotations:
          summary: "{{ $labels.job }} at {{ $labels.instance }} is down"
          description: "Prometheus has not scraped {{ $labels.instance }} for a minute."
      # The farm runs one evaluation per day (the compose default job, or the k8s CronJob). "The last
      # run" is what the rules recorded a day earlier: the last Wilson interval seen in the day before
      # that. The alert needs at least 10 episodes in the current run.
      - alert: FlareSuccessRateBelowLastRun
        expr: >-
          (flare:success_rate:ratio and flare:episodes:sum >= 10)
          < on (task, method) last_over_time(flare:success_rate:wilson_lower95[1d] offset 1d)
        for: 10m
        labels:
          severity: ticket
        annotations:
          summary: "{{ $labels.method }} on {{ $labels.task }}: success rate {{ $value | humanizePercentage }} is below the last run's interval"
          description: "The success rate fell below the lower end of the previous run's 95% Wilson interval."
