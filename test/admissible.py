"""An independent check of the diagnosis findings against their declared ranges: every
fitted value (each element of a list) of every finding lies within the range the
finding's JSON declares for it (the candidate's physically admissible range; a null
bound is an unbounded side)."""
import math


def outside_ranges(findings: list[dict]) -> list[str]:
    """``effect: name = value not in [lo, hi]`` for every fitted value of the JSON
    ``findings`` outside its declared range (an empty list when all are within)."""
    bad = []
    for f in findings:
        for name, (lo, hi) in (f.get('ranges') or {}).items():
            value = f['parameters'].get(name)
            if value is None:
                continue
            for v in (value if isinstance(value, list) else [value]):
                if not (isinstance(v, (int, float)) and math.isfinite(v)
                        and (lo is None or lo <= v) and (hi is None or v <= hi)):
                    bad.append(f'{f["effect"]}: {name} = {v} not in [{lo}, {hi}]')
    return bad
