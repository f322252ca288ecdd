"""Translation of our formula trees to rtamt (an independent reference), shared by the tests and
benchmarks/stl_robustness.py."""

from torchrl_stl.stl import Always, And, Eventually, Implies, Not, Or, Predicate, Until


def to_rtamt(phi) -> str:
    """Our formula -> rtamt discrete-time syntax; non-strict ``a U b`` as rtamt's ``a U (a & b)``."""

    def iv(i):
        return f"[{i.lo}:{i.hi}]"

    if isinstance(phi, Predicate):
        return f"({phi.channel} {'>=' if phi.greater else '<='} {phi.threshold})"
    if isinstance(phi, Not):
        return f"(not {to_rtamt(phi.child)})"
    if isinstance(phi, (And, Or)):
        return "(" + (" and " if isinstance(phi, And) else " or ").join(map(to_rtamt, phi.args)) + ")"
    if isinstance(phi, Implies):
        return f"({to_rtamt(phi.lhs)} implies {to_rtamt(phi.rhs)})"
    if isinstance(phi, Eventually):
        return f"(eventually{iv(phi.interval)} {to_rtamt(phi.child)})"
    if isinstance(phi, Always):
        return f"(always{iv(phi.interval)} {to_rtamt(phi.child)})"
    if isinstance(phi, Until):
        a, b = to_rtamt(phi.lhs), to_rtamt(phi.rhs)
        return f"({a} until{iv(phi.interval)} ({a} and {b}))"
    raise TypeError(type(phi))


def rtamt_spec(phi, signals):
    """A parsed rtamt offline discrete-time specification of ``phi`` over ``signals``."""
    import rtamt

    spec = rtamt.StlDiscreteTimeSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.spec = to_rtamt(phi)
    spec.parse()
    return spec
