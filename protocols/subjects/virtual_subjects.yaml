# Virtual subjects (controller/subject.py), named V01, V02, ... apart from the pseudonyms of
# real subjects (sub-01); S01, ... (their names before) are still accepted. The hand is a
# spring-damper to an intended trajectory that leads the reference while assisting and lags it
# while resisting. Units: N/m, N s/m, s, m, N.
# Hand stiffness and damping lie in the ranges of published pHRI simulations; the leads and lags
# are long (0.7-1.5 s) so that the hand, as in the paper's trials, pulls the arm
# well off the reference when the admittance is soft.
subjects:
  - name: V01
    former_names: [S01]
    seed: 101
    hand_stiffness: 100
    hand_damping: 12
    assist_lead: 1.0
    resist_lag: 0.9
    lateral_offset: [0.01, 0.0, -0.005]
    noise_std: 0.4
    bias: [0.5, -0.3, -1.5]
    force_limit: 40
    tremor_amplitude: 0.3
    tremor_frequency: 8.0
    reaction_time: 0.3
  - name: V02
    former_names: [S02]
    seed: 202
    hand_stiffness: 160
    hand_damping: 15
    assist_lead: 0.8
    resist_lag: 0.8
    lateral_offset: [-0.01, 0.0, 0.01]
    noise_std: 0.3
    bias: [-0.4, 0.2, -2.0]
    force_limit: 45
    tremor_amplitude: 0.2
    tremor_frequency: 9.0
    reaction_time: 0.25
  - name: V03
    former_names: [S03]
    seed: 303
    hand_stiffness: 70
    hand_damping: 10
    assist_lead: 1.3
    resist_lag: 1.1
    lateral_offset: [0.015, 0.0, 0.0]
    noise_std: 0.5
    bias: [0.8, 0.5, -1.0]
    force_limit: 35
    tremor_amplitude: 0.5
    tremor_frequency: 7.0
    reaction_time: 0.4
  - name: V04
    former_names: [S04]
    seed: 404
    hand_stiffness: 200
    hand_damping: 18
    assist_lead: 0.7
    resist_lag: 0.7
    lateral_offset: [0.0, 0.0, -0.01]
    noise_std: 0.35
    bias: [0.2, -0.6, -2.5]
    force_limit: 50
    tremor_amplitude: 0.2
    tremor_frequency: 10.0
    reaction_time: 0.2
  - name: V05
    former_names: [S05]
    seed: 505
    hand_stiffness: 120
    hand_damping: 14
    assist_lead: 1.1
    resist_lag: 1.2
    lateral_offset: [-0.005, 0.0, 0.005]
    noise_std: 0.45
    bias: [-0.7, 0.0, -1.8]
    force_limit: 40
    tremor_amplitude: 0.4
    tremor_frequency: 6.0
    reaction_time: 0.35
  - name: V06
    former_names: [S06]
    seed: 606
    hand_stiffness: 50
    hand_damping: 8
    assist_lead: 1.5
    resist_lag: 1.4
    lateral_offset: [0.02, 0.0, -0.01]
    noise_std: 0.6
    bias: [1.0, 0.3, -3.0]
    force_limit: 30
    tremor_amplitude: 1.0
    tremor_frequency: 5.0
    reaction_time: 0.5
