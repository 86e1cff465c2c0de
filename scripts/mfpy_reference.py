"""Reference values for tests/tire_mf52.rs (Mz and camber), from MFPy, an independent
MF 5.2 implementation: github.com/jmcavalcante/MFPy, mfpy/equations.py.

    git clone https://github.com/jmcavalcante/MFPy /tmp/MFPy
    python3 scripts/mfpy_reference.py /tmp/MFPy      # needs numpy only

Mz is MFPy's combined-slip MZ_combined at kappa = 0 (its pure MZ_pure multiplies Mzr by
cos(alpha) twice, once in Dr and once more; the combined form carries it once).
"""
import importlib.util
import os
import re
import sys
import types

MFPY = sys.argv[1] if len(sys.argv) > 1 else "/tmp/MFPy"
TIRES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "tires")
spec = importlib.util.spec_from_file_location("equations", os.path.join(MFPY, "mfpy", "equations.py"))
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
P = module.pacejka

def read_tir(path):
    d = {}
    for line in open(path, encoding='latin-1'):
        line = line.split('$')[0].split('!')[0]
        m = re.match(r"\s*([A-Za-z0-9_]+)\s*=\s*([-+0-9.eE]+)\s*$", line)
        if m:
            d[m.group(1).upper()] = float(m.group(2))
    return d

def evaluate(c, fz, kappa, alpha, gamma, vx=16.0):
    g = lambda k: c.get(k, 0.0)
    sc = types.SimpleNamespace(**{k: c.get(k, 1.0) for k in
        ['LCX','LFZO','LMUX','LEX','LKX','LHX','LVX','LCY','LMUY','LKY','LHY','LVY','LEY',
         'LTR','LRES','LXAL','LVYKA','LYKA','LS']})
    x = (alpha, kappa, gamma, fz, vx)
    fz0 = c['FNOMIN']; r0 = c['UNLOADED_RADIUS']
    fx0 = P.FX_pure(x, *[g(k) for k in ['PCX1','PDX1','PDX2','PDX3','PEX1','PEX2','PEX3','PEX4','PKX1','PKX2','PKX3','PHX1','PHX2','PVX1','PVX2']], fz0, scaling_coefficients=sc)
    fy0 = P.FY_pure(x, *[g(k) for k in ['PCY1','PDY1','PDY2','PDY3','PEY1','PEY2','PEY3','PEY4','PKY1','PKY2','PKY3','PHY1','PHY2','PHY3','PVY1','PVY2','PVY3','PVY4']], fz0, scaling_coefficients=sc)
    mz0 = P.MZ_pure(x, *[g(k) for k in ['QBZ1','QBZ2','QBZ3','QBZ4','QBZ5','QBZ9','QBZ10','QCZ1','QDZ1','QDZ2','QDZ3','QDZ4','QDZ6','QDZ7','QDZ8','QDZ9','QEZ1','QEZ2','QEZ3','QEZ4','QEZ5','QHZ1','QHZ2','QHZ3','QHZ4']], fz0, r0, fy0, scaling_coefficients=sc)
    fx = P.FX_combined(x, *[g(k) for k in ['RBX1','RBX2','RCX1','REX1','REX2','RHX1']], fz0, fx0, scaling_coefficients=sc)
    fy = P.FY_combined(x, *[g(k) for k in ['RBY1','RBY2','RBY3','RCY1','REY1','REY2','RHY1','RHY2','RVY1','RVY2','RVY3','RVY4','RVY5','RVY6']], fz0, fy0, scaling_coefficients=sc)
    mz = P.MZ_combined(x, *[g(k) for k in ['SSZ1','SSZ2','SSZ3','SSZ4']], fz0, r0, fx, fy, mz0, fx0, fy0, scaling_coefficients=sc)
    return float(fx[0]), float(fy[0]), float(mz[0]), float(fy0[5]), float(fy0[6])

for name, points in [('sedan_245_40R18_pac2002.tir', [(4850,0,0.05,0),(4850,0,-0.10,0),(2000,0,0.05,0),(4850,0,0.05,0.03),(4850,0,-0.05,-0.03),(4850,0,0,0.05)]),
                     ('mf52_235_85R16_example.tir', [(6000,0,0.08,0),(6000,0,-0.15,0),(9416.6,0,0.03,0),(6000,0,0.08,0.04),(6000,0,-0.08,0.04),(6000,0,0,0.05)])]:
    c = read_tir(os.path.join(TIRES, name))
    print(name, 'Fz0*LFZO', c['FNOMIN']*c.get('LFZO',1))
    for fz,k,a,gm in points:
        fx, fy, mz, dy, ey = evaluate(c, fz, k, a, gm)
        print(f"  Fz {fz} kappa {k} alpha {a} gamma {gm}: Fx {fx:.4f} Fy {fy:.4f} Mz {mz:.4f} (Ey {ey:.4f})")
