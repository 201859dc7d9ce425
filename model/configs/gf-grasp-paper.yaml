# Paper sizes and schedule (appendix): 1200 epochs + 100 with the part loss, Adam 1e-4
# halved at half, KL 0 for 1/6 then linear to 0.1 over 1/6. The appendix gives no batch
# size; 80 grasps x 20,000 query points per step is the official code's specs.json.
inherit_from: default.yaml
data:
  queries_per_grasp: 20000
train:
  epochs: 1300
  batch_size: 80
