import sys, json, gymnasium as gym, numpy as np, octscan_env
from baselines.servo import QPVisualServo, ServoConfig
from baselines.rollout import run_episode
env_id=sys.argv[1]; mode=sys.argv[2]; n=int(sys.argv[3]); kw=json.loads(sys.argv[4]) if len(sys.argv)>4 else {}
over=json.loads(sys.argv[5]) if len(sys.argv)>5 else {}
env=gym.make(env_id, **kw)
pol=QPVisualServo.from_env(env, ServoConfig.paper() if mode=="paper" else None, **over)
cov=[];img=[];viol=0;fin=0;st=[]
for s in range(10000,10000+n):
    r=run_episode(env,pol,seed=s)
    cov.append(r.coverage); viol+=r.safety_violations>0; fin+=r.finished; st.append(r.steps)
    e=r.errors
    img.append(np.mean(e["image_px"]) if isinstance(e,dict) else np.nan)
print(f"{env_id} {mode} {kw} {over}: cov {np.mean(cov):.3f} min {np.min(cov):.3f} img {np.nanmean(img):.2f} viol {viol}/{n} fin {fin} steps {np.mean(st):.0f}")
