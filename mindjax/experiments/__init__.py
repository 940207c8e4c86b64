"""The paper's experiments on mindjax houses (the scripts in experiments/ call these).

    table1     Blindfold, PACMAN (BC, BC+REINFORCE, BC+A2C), MIND (BC, BC+A2C), forward-only, random
    ablation   MIND (BC+A2C) without r_p, without r_m, without both (the paper's Figure 5)
    fewshot    navigators trained on 50..400 validation questions, MIND vs PACMAN (Figures 4 and 6)
"""
