"""Does the shipped `paper` read-out follow a speed change if its tap lags are scaled by
v0/v ("taps in distance")? A NumPy run of the exported model (scripts/check_export.py's front
end and LSTM) with the lags scaled; BENCHMARKS.md, "The wheelbase read-out".

usage: roadsense export --checkpoint checkpoints/paper --out /tmp/nl/paper.safetensors
       roadsense simulate --config configs/sim/c65.json --seed 9001 --out /tmp/sp/c65.csv
       python3 scripts/lag_scaling_study.py /tmp/sp/c65.csv
"""
import json,sys,struct,numpy as np
sys.path.insert(0, __import__('os').path.dirname(__file__))
from check_export import read_safetensors, front_end, sigmoid
t,meta=read_safetensors('/tmp/nl/paper.safetensors')
fir=meta['fir']
def load(f):
    h=open(f).readline().strip().split(',')
    d=np.loadtxt(f,delimiter=',',skiprows=1)
    return {c:d[:,i] for i,c in enumerate(h)}
def lags_of(fir):
    lags,last=[],0
    for span in fir["taps"]:
        lag=last+span["every_samples"]
        while lag<=span["until_samples"]:
            lags.append(lag); lag+=span["every_samples"]
        last=lags[-1]
    return lags
def interp(raw,p):
    # raw (T,n); p positions (T,) float; zero before 0
    T=raw.shape[0]
    i0=np.floor(p).astype(int); fr=p-i0
    out=np.zeros((len(p),raw.shape[1]))
    ok=i0>=0
    a=raw[np.clip(i0,0,T-1)]; b=raw[np.clip(i0+1,0,T-1)]
    v=a*(1-fr)[:,None]+b*fr[:,None]
    out[ok]=v[ok]
    # partial: between -1 and 0 -> interpolate with zero
    part=(i0==-1)
    out[part]=(raw[0]*fr[part,None])
    return out
def lstm_seq(x):
    h_seq=x[None]
    for k in range(meta['layers']):
        w_ih,w_hh=t[f"weight_ih_l{k}"],t[f"weight_hh_l{k}"]
        b=t[f"bias_ih_l{k}"]+t[f"bias_hh_l{k}"]
        pre=h_seq[0]@w_ih.T+b
        H=w_hh.shape[1]; h=np.zeros(H); c=np.zeros(H); outs=np.zeros((x.shape[0],H))
        for s in range(x.shape[0]):
            z=pre[s]+w_hh@h
            i,f,g,o=np.split(z,4)
            c=sigmoid(f)*c+sigmoid(i)*np.tanh(g); h=sigmoid(o)*np.tanh(c); outs[s]=h
        h_seq=outs[None]
    return h_seq[0]@t["head.weight"].T+t["head.bias"]
def run(f, mode, v0=60/3.6, scale_blocks=True, min_lag=0, use_lstm=True):
    d=load(f)
    raw=np.stack([d[c] for c in meta['input_names']],1)
    raw=(raw-np.array(meta['input_mean']))/np.array(meta['input_std'])
    T=raw.shape[0]
    chans=front_end(meta,raw[None])[0]
    v=d['meas_speed_mps']
    s=v0/np.maximum(v,1.0) if mode=='dist' else np.ones(T)
    tt=np.arange(T).astype(float)
    feats=[chans]
    for L in lags_of(fir):
        if L<=min_lag:
            p=tt-L
        else:
            p=tt-min_lag-(L-min_lag)*s
        feats.append(interp(raw,p))
    b=fir['blocks']['length_samples']; C=np.vstack([np.zeros((1,raw.shape[1])),np.cumsum(raw,0)])
    def Cat(p):  # cumulative sum at fractional position p (sum of samples < p), zero below 0
        return interp(C, p)  # C[k]=sum of first k samples
    for j in range(fir['blocks']['count']):
        sb = s if scale_blocks else np.ones(T)
        hi=tt+1-j*b*sb; lo=tt+1-(j+1)*b*sb
        feats.append((Cat(np.maximum(hi,0))-Cat(np.maximum(lo,0)))/b)
    F=np.concatenate(feats,1)
    edges=fir['startup_edges_samples']
    band=np.searchsorted(np.array(edges),tt,side='right')
    W=t['fir.weight']; B=t['fir.bias']; nl=len(fir['noise_levels'])
    y=np.zeros((T,8))
    for bd in np.unique(band):
        m=band==bd; r=bd*nl+0
        y[m]=F[m]@W[8*r:8*r+8].T+B[8*r:8*r+8]
    if use_lstm: y+=lstm_seq(chans)
    y=y*np.array(meta['output_std'])+np.array(meta['output_mean'])
    out=[]
    for i,w in enumerate(['lf','lr','rf','rr']):
        err=y[:,i]-d['fz_%s_n'%w]
        out.append(np.mean(np.sqrt(np.cumsum(err**2)/np.arange(1,T+1))))
    return out
if __name__=='__main__':
    f=sys.argv[1]
    for args in [dict(mode='time'),dict(mode='dist'),dict(mode='dist',scale_blocks=False),dict(mode='dist',min_lag=60)]:
        print(args, ' '.join('%.0f'%x for x in run(f,**args)))
