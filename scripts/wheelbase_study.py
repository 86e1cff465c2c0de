"""The study behind the wheelbase read-out (BENCHMARKS.md, "The wheelbase read-out"): ridge
fits of the paper's five inputs with taps from now only, or also from 1..n wheelbases back in
distance (integrated from meas_speed_mps), on a dataset over 30-120 km/h, scored on selection
seeds. NumPy only.

usage: roadsense dataset --config configs/data/wheels-speed.json --out /tmp/sp/ds
       for s in 201 202 203; do for c in c60 c65 c70 speed_60_70_60 speed_40_100; do
         roadsense simulate --config configs/sim/$c.json --seed $s --out /tmp/sp/t_${c}_$s.csv; done; done
       python3 scripts/wheelbase_study.py time-only x4 x4b x6
"""
import json, sys, time
import numpy as np
DS='/tmp/sp/ds'
man=json.load(open(DS+'/manifest.json'))
names=man['input_names']
norm=man['normalization']
PAPER=[0,1,2,3,4]
L=1.11+1.67; FS=1000.0
def grid(spec):
    g=[]
    for lo,hi,st in spec:
        g+=list(range(lo,hi,st))
    return np.array(sorted(set(g)))
def read_run(i):
    b=open(f'{DS}/runs/run_{i:05d}.bin','rb').read()
    s,ni,no=np.frombuffer(b[8:20],'<u4')
    f=np.frombuffer(b[20:],'<f4').astype(np.float64)
    x=f[:s*ni].reshape(s,ni); y=f[s*ni:].reshape(s,no)
    return x,y
def positions(v,n):
    # p_n(t): fractional sample index where the car was n wheelbases back
    S=np.concatenate([[0.0],np.cumsum(v[:-1]/FS)])   # distance at each sample
    target=S-n*L
    p=np.interp(target,S,np.arange(len(S)),left=-1e9)
    return p
def gather(raw,q):
    T=raw.shape[0]
    i0=np.floor(q).astype(np.int64); fr=q-i0
    ok0=(i0>=0)&(i0<T); ok1=(i0+1>=0)&(i0+1<T)
    a=np.where(ok0[:,None],raw[np.clip(i0,0,T-1)],0.0)
    b=np.where(ok1[:,None],raw[np.clip(i0+1,0,T-1)],0.0)
    return a*(1-fr)[:,None]+b*fr[:,None]
class Feat:
    def __init__(s,cols,shifts,g0,g1,speed_gain=False,blocks=0):
        s.cols=cols; s.shifts=shifts; s.g0=g0; s.g1=g1; s.speed_gain=speed_gain; s.blocks=blocks
    def __call__(s,x,rows):
        raw=(x[:,s.cols]-np.array(norm['input_mean'])[s.cols])/np.array(norm['input_std'])[s.cols]
        v=np.maximum(x[:,names.index('meas_speed_mps')],1.0)
        F=[np.ones((len(rows),1))]
        for n in range(s.shifts):
            p=positions(v,n)[rows] if n>0 else rows.astype(float)
            for tau in (s.g0 if n==0 else s.g1):
                F.append(gather(raw,p-tau))
        if s.blocks:
            C=np.vstack([np.zeros((1,raw.shape[1])),np.cumsum(raw,0)])
            for j in range(s.blocks):
                hi=rows+1-j*20; lo=rows+1-(j+1)*20
                F.append((C[np.maximum(hi,0)]-C[np.maximum(lo,0)])/20.0)
        F=np.concatenate(F,1)
        if s.speed_gain:
            dv=((v[rows]-60/3.6)/(60/3.6))[:,None]
            F=np.concatenate([F,F[:,1:1+len(s.cols)*20]*dv],1)
        return F
def targets(y):
    t=np.empty_like(y)
    t[:,:4]=(y[:,:4]-np.array(norm['output_mean'])[:4])/1000.0
    t[:,4:]=(y[:,4:]-np.array(norm['output_mean'])[4:])/0.01
    return t
def fit(feat,runs,every=7,start=1000,lams=(1e-8,1e-7,1e-6,1e-5),tag='x'):
    G=None;B=None;t0=time.time()
    for j,i in enumerate(runs):
        x,y=read_run(i)
        rows=np.arange(start+(i%every),x.shape[0],every)
        F=feat(x,rows); Y=targets(y[rows])
        if G is None: G=np.zeros((F.shape[1],F.shape[1])); B=np.zeros((F.shape[1],8))
        G+=F.T@F; B+=F.T@Y
        if j%100==0: print(' fit',j,len(runs),'%.0fs'%(time.time()-t0),'features',F.shape[1],flush=True)
    np.save(f'/tmp/sp/G_{tag}.npy',G); np.save(f'/tmp/sp/B_{tag}.npy',B)
    tr=np.trace(G)/G.shape[0]
    W={}
    for lam in lams:
        W[lam]=np.linalg.solve(G+lam*tr*np.eye(G.shape[0]),B)
    return W
def score(feat,W,x,y,settle=0):
    rows=np.arange(x.shape[0])
    F=feat(x,rows); Y=targets(y)
    P=F@W
    e=(P-Y); e[:,:4]*=1000.0; e[:,4:]*=0.01
    T=len(rows)
    mr=[np.mean(np.sqrt(np.cumsum(e[:,k]**2)/np.arange(1,T+1))) for k in range(8)]
    after=[np.sqrt(np.mean(e[2000:,k]**2)) for k in range(8)]
    return mr,after,e
m=json.load(open(DS+'/manifest.json'))
train=[i for i,r in enumerate(m['runs']) if r['split']=='train']
def load_csv(f):
    h=open(f).readline().strip().split(',')
    d=np.loadtxt(f,delimiter=',',skiprows=1)
    x=np.stack([d[:,h.index(c)] for c in names],1)
    y=np.stack([d[:,h.index(c)] for c in man['output_names']],1)
    return x,y
tests={}
for c in ['c60','c65','c70','speed_60_70_60','speed_40_100']:
    tests[c]=[load_csv(f'/tmp/sp/t_{c}_{s}.csv') for s in (201,202,203)]
g0=grid([(0,30,1),(30,150,3),(150,600,10),(600,2001,50)])
g1=grid([(0,30,1),(30,150,3),(150,401,10)])
g1b=grid([(0,30,1),(30,150,3),(150,400,10),(400,1001,25)])
variants={'time-only':Feat(PAPER,1,g0,g1),'x4':Feat(PAPER,4,g0,g1),'x4b':Feat(PAPER,4,g0,g1b,blocks=150),'x6':Feat(PAPER,6,g0,g1)}
which=sys.argv[1:] or list(variants)
for name in which:
    feat=variants[name]
    t0=time.time()
    W=fit(feat,train,tag=name)
    print(name,'fit %.0fs'%(time.time()-t0))
    for lam,w in W.items():
        line=[]
        for c,runs in tests.items():
            fm=[];fa=[];rm=[]
            for x,y in runs:
                mr,af,e=score(feat,w,x,y)
                fm.append(max(mr[:4])); fa.append(max(af[:4]))
            line.append('%s %.0f/%.0f'%(c,np.mean(fm),np.mean(fa)))
        print(' lam %g:'%lam,' | '.join(line),flush=True)
