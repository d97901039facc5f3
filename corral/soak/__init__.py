"""``corral soak``: a realtime run under a seeded fault schedule (schedule, injector, verdict, report)."""
