"""Before/after of one study's people across two versions' ledgers (the same seeds draw the same people).

    python studies/compare_versions.py BEFORE/ledger.sqlite AFTER/ledger.sqlite [PEOPLE]

Prints, for each ledger over people 0..PEOPLE-1: belief_mpc's paired reduction of interaction time against
admittance_only and point_estimate (median, p10, p90, share worse off) and each policy's interaction
median [p10, p90], error median and later pours without a push. The README's 0.2.2 -> 0.3.1 figures.
"""
import sqlite3, json, numpy as np, sys
def load(path, maxp):
    c=sqlite3.connect(path); d={}
    for p,pol,s in c.execute("select person,policy,summary_json from runs where status='done' and person<?", (maxp,)):
        d[(p,pol)]=json.loads(s)
    return d
maxp = int(sys.argv[3]) if len(sys.argv) > 3 else 25
a=load(sys.argv[1],maxp); b=load(sys.argv[2],maxp)
def red(d, ours, other):
    r=[]
    for p in range(maxp):
        if (p,ours) in d and (p,other) in d and d[(p,other)]['interaction_s']>0:
            r.append((d[(p,other)]['interaction_s']-d[(p,ours)]['interaction_s'])/d[(p,other)]['interaction_s'])
    r=np.array(r); return len(r), np.median(r), np.percentile(r,10), np.percentile(r,90), np.mean(r<0)
for name,d in (("before",a),("after",b)):
    for other in ("admittance_only","point_estimate"):
        n,m,p10,p90,w=red(d,"belief_mpc",other); print(f"{name} vs {other}: n={n} median {100*m:.1f} % p10 {100*p10:.1f} % p90 {100*p90:.1f} % worse off {100*w:.0f} %")
    for pol in ("belief_mpc","admittance_only","point_estimate"):
        x=[d[(p,pol)]['interaction_s'] for p in range(maxp) if (p,pol) in d]
        e=[abs(d[(p,pol)]['rel_error']) for p in range(maxp) if (p,pol) in d]
        later=[q for p in range(maxp) if (p,pol) in d for q in d[(p,pol)]['pours'][1:]]
        nopush=sum(q['interaction_s']==0 for q in later)
        print(f"  {name} {pol}: interaction median {np.median(x):.1f} s [p10 {np.percentile(x,10):.1f}, p90 {np.percentile(x,90):.1f}], error median {100*np.median(e):.2f} %, later pours no push {nopush}/{len(later)}, later-pour pushing median {np.median([q['interaction_s'] for q in later]) if later else float('nan'):.2f} s")
