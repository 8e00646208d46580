# Heavy vehicle of the mixed flow (project's choice): the car's driver (conf/vtype/car.yaml: IDM, LC2013,
# paper, Simulation) with a truck's body and dynamics; gaps to it use its actual 12 m length.
defaults:
  - car
  - _self_

vClass: truck
length: 12.0
minGap: 3.0
maxSpeed: 23.0
accel: 1.3
decel: 4.0
tau: 1.5
speedFactor: "normc(0.85,0.05,0.7,1.0)"
