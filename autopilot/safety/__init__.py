"""The vehicle's self-protection logic: pure decisions (battery, and later fence and link loss) that
the commander turns into mode changes, STATUSTEXT and arming refusals."""
