"""Method quality with automatic regions (segment.py) vs the authored faceRegion.

    PYTHONPATH=. python benchmarks/eval_segments.py style 6
"""
import sys, numpy as np, time
from pathlib import Path; R=Path(__file__).resolve().parents[1]; sys.path.insert(0,str(R/'benchmarks')); sys.path.insert(0,str(R))
import bench_style as b
from usdfacekey.engine import metrics as ev
from usdfacekey.engine.method import generate_shapes, plain_transfer
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import TransferSolver
from usdfacekey.engine.gradients import deformation_gradients, inverse_frames
from usdfacekey.regions.segment import segment_regions
for pair in sys.argv[1].split(','):
  src,tgt,tm,training,truth,held=b.load_pair(pair)
  solver=TransferSolver(tgt.points,tm.triangles)
  D,_=plain_transfer(solver,src.points,tm.triangles,src.offsets)
  t=time.time()
  G=deformation_gradients(inverse_frames(tgt.points,tm.triangles,solver.degenerate),tgt.points[None]+D,tm.triangles)
  fr,names=segment_regions(tgt.points,tm.triangles,tm.triangle_face,tm.face_count,G,count=int(sys.argv[2]))
  print(pair,'segment %.1fs'%(time.time()-t),len(names),names, np.bincount(fr))
  idx=[src.names.index(n) for n in held]; true=np.stack([truth[n] for n in held])
  out={}
  for lab,(reg,rn) in {'authored':(tgt.face_regions,tgt.region_names),'auto':(fr,names)}.items():
    for v in ['transfer','published','default']:
      r=generate_shapes(tgt.points,tm.triangles,src.points,tm.triangles,src.offsets,src.names,training,reg[tm.triangle_face],rn,solver=solver,options=MethodOptions(**b.VARIANTS[v]))
      out[(lab,v)]=ev.evaluate(r.offsets[idx],true,held,0.1,rest_points=tgt.points,triangles=tm.triangles)
  for k,e in out.items():
    s=ev.summary(e,out[('authored','transfer')]); print(pair,k,'rms %.3f ratio %.3f cos %.4f peak %.3f worse %d flips %d'%(s['rms'],s['rms_ratio'],s['cosine'],s['peak'],s['worse10'],s['flips']),flush=True)
