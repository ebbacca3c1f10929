"""The reference paper's published numbers the studies are set beside (Abdolmohammadi, Mojahed, Ravani, Nazari,
"Optimal Path Planning for Wheel Loader Automation Enabled by Efficient Soil–Tool Interaction Modeling", Results)."""

#: Sobol total-order ranking of mean F_R (Fig. 3): n, then k_c and k_φ, then C_a > C > γ > δ > φ.
SOBOL_RANKING: tuple[str, ...] = ("n", "k_c", "k_phi", "C_a", "C", "gamma", "delta", "phi")
#: Median identification time, s (Sec. III-C): full model ~39 s (also quoted as 40 s), the nominated
#: ROM φ*+γ* 29 s (27 % less); φ* or C* alone 28–30 s; γ*+C* the shortest, ~18 s.
IDENTIFY_FULL_S = 39.0
IDENTIFY_ROM_S = 29.0
IDENTIFY_ROM = "phi*+gamma*"
IDENTIFY_SHORTEST = ("gamma*+C*", 18.0)
#: Planner: total NLP solve time with IPOPT on a 14th-gen Intel i9, s.
PLANNER_SOLVE_S = 1.2
#: Planner: final bucket tilt of the optimal plan, rad (Fig. 5b).
PLANNER_FINAL_TILT = 0.35
#: Algoryx validation (Fig. 6): J/kg of the optimal path and of the comparison paths.
ENERGY_OPTIMAL_J_PER_KG = 17.0
ENERGY_BASELINE_J_PER_KG = {"bezier": (20.0, 21.0), "linear": (22.0, 23.0), "stepwise": (24.0, 25.0)}
#: The comparison paths' excess energy over the optimal path, percent ("+15–25 %", "+30 %", "+40 %");
#: the abstract calls this 15–40 % energy savings.
ENERGY_EXCESS_PCT = {"bezier": (15.0, 25.0), "linear": (30.0, 30.0), "stepwise": (40.0, 40.0)}
ENERGY_SAVINGS_PCT = (15.0, 40.0)
#: Payloads of Fig. 6, kg: optimal ~130, Bézier 125–135, linear ~115, stepwise ~155.
PAYLOAD_KG = {"optimal": (130.0, 130.0), "bezier": (125.0, 135.0), "linear": (115.0, 115.0),
              "stepwise": (155.0, 155.0)}
