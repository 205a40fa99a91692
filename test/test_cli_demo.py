"""`piezo-force demo`: the paper's experiments, bags, plots and the summary table."""
import json

import pytest

from piezo_force_control.cli import main


def test_demo_reproduces_the_papers_identified_values(tmp_path, capsys):
    out = tmp_path / 'demo'
    assert main(['demo', '--out', str(out)]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    rows = {r['quantity']: r for r in summary['rows']}
    for name, rel in (('alpha_o [nm/V]', 0.05), ('alpha_e [nm/V]', 0.10),
                      ('sp [um/mN]', 0.01)):
        assert rows[name]['simulated'] == pytest.approx(rows[name]['paper'], rel=rel)
    assert 3.0 < rows['creep over 60 s [% of step]']['simulated'] < 7.0
    for png in ('slow_sine', 'weight_test', 'step_response', 'creep', 'harmonic'):
        data = (out / 'plots' / f'{png}.png').read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000
    for bag in ('slow_sine', 'weight_test', 'step_response', 'creep'):
        assert (out / 'bags' / bag / 'metadata.yaml').exists()
    table = capsys.readouterr().out
    assert 'alpha_o' in table and 'paper' in table
    # a second run replaces its own folder, but never someone else's
    assert main(['demo', '--out', str(out)]) == 0
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'data.txt').write_text('x')
    assert main(['demo', '--out', str(other)]) == 2
    assert (other / 'data.txt').exists()
