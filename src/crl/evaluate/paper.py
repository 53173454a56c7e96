"""The paper's own numbers (Lin, Han, Wu et al., Sensors 2025, tables 5-8), printed beside ours.

Transcribed as printed, with the paper's inconsistencies noted in ``PAPER["notes"]``. Each row
is [success rate %, SPL %, extra distance mean m, std m, average velocity mean m/s, std m/s].
The paper flew AirSim with its own UAVs and scenes; our simulator is PyBullet, so these are a
reference for the shape of the result, not numbers ours should equal.
"""

from __future__ import annotations

from crl.finetune.methods import METHODS
from crl.pretrain.objectives import OBJECTIVES

PAPER = {'source': 'Lin, Han, Wu et al., Sensors 2025, 25(11), 3303, tables 5-8 and section 4.4 (AirSim, 8 UAVs, 4 '
           'obstacles). Metrics: success rate %, SPL %, extra distance m (mean, std), average velocity m/s (mean, '
           'std).',
 'notes': ["Table 6 prints the dust CRL success as '8.1 (up 8.3)'; 59.8 + 8.3 = 68.1, recorded here as 68.1.",
           "Table 7's CRL row repeats table 5's cube row for SR/SPL/extra distance but gives 0.860 m/s; table 5's "
           'cuboid CRL row differs (74.4, 63.0, 1.851/1.820, 0.803/0.136). Both are transcribed as printed.',
           'Table 8 lost its check marks in the text; the row order follows section 4.3.4: neither, decorrelation '
           'only, invariance only, both.'],
 'columns': ['success_rate',
             'spl',
             'extra_distance_mean',
             'extra_distance_std',
             'avg_velocity_mean',
             'avg_velocity_std'],
 'table5_shapes': {'cube': {'seen': True,
                            'sac_rae': [67.6, 58.3, 1.483, 1.436, 0.771, 0.158],
                            'crl': [74.4, 62.5, 1.542, 1.519, 0.806, 0.125]},
                   'sphere': {'seen': True,
                              'sac_rae': [68.3, 58.4, 1.68, 1.709, 0.783, 0.16],
                              'crl': [73.4, 62.2, 1.735, 1.718, 0.814, 0.132]},
                   'triangle': {'seen': False,
                                'sac_rae': [72.5, 62.1, 1.535, 1.622, 0.775, 0.164],
                                'crl': [76.3, 64.4, 1.815, 1.802, 0.809, 0.135]},
                   'cylinder': {'seen': False,
                                'sac_rae': [67.6, 58.6, 1.646, 1.621, 0.783, 0.155],
                                'crl': [72.1, 61.7, 1.853, 1.81, 0.81, 0.138]},
                   'pentahedron': {'seen': False,
                                   'sac_rae': [67.3, 56.7, 1.575, 1.546, 0.784, 0.153],
                                   'crl': [73.8, 61.8, 1.651, 1.623, 0.813, 0.13]},
                   'cuboid': {'seen': False,
                              'sac_rae': [68.2, 59.3, 1.635, 1.578, 0.799, 0.131],
                              'crl': [74.4, 63.0, 1.851, 1.82, 0.803, 0.136]},
                   'mixed': {'seen': False,
                             'sac_rae': [67.1, 60.4, 1.646, 1.601, 0.801, 0.129],
                             'crl': [74.2, 62.9, 1.858, 1.826, 0.805, 0.131]}},
 'table6_weather_cube': {'rain': {'seen': True,
                                  'sac_rae': [63.6, 51.2, 2.653, 3.143, 0.424, 0.137],
                                  'crl': [69.5, 54.3, 2.163, 3.785, 0.374, 0.115]},
                         'snow': {'seen': False,
                                  'sac_rae': [61.8, 51.1, 2.699, 2.685, 0.406, 0.131],
                                  'crl': [71.2, 56.4, 2.432, 3.773, 0.385, 0.112]},
                         'dust': {'seen': False,
                                  'sac_rae': [59.8, 51.7, 3.124, 2.62, 0.371, 0.131],
                                  'crl': [68.1, 58.1, 2.399, 4.079, 0.381, 0.109]},
                         'fog': {'seen': False,
                                 'sac_rae': [57.9, 49.8, 2.965, 2.545, 0.387, 0.134],
                                 'crl': [69.5, 59.7, 2.447, 4.786, 0.379, 0.124]}},
 'table7_methods_four_cuboids': {'sac_rae': [68.2, 59.3, 1.635, 1.578, 0.799, 0.131],
                                 'autoaugment': [68.8, 61.2, 1.505, 2.881, 0.398, 0.131],
                                 'drac': [69.8, 61.5, 1.538, 2.693, 0.379, 0.122],
                                 'se': [70.1, 61.6, 1.564, 2.648, 0.377, 0.122],
                                 'crl': [74.4, 62.5, 1.542, 1.519, 0.86, 0.125]},
 'table8_ablation': {'neither': [68.2, 59.3, 1.635, 1.578, 0.799, 0.131],
                     'decorrelation': [69.6, 60.1, 1.584, 1.539, 0.814, 0.129],
                     'invariance': [70.3, 60.4, 1.603, 1.554, 0.821, 0.122],
                     'both': [74.4, 62.5, 1.542, 1.519, 0.86, 0.125]},
 'figure7_scalability_quoted': {'uavs_14': {'sac_rae': 60.3, 'crl': 65.9}}}

COLUMNS = tuple(PAPER["columns"])

# Our method labels -> the paper's row keys.
MAIN_METHODS = {"rae": "sac_rae", "rae-flown": "sac_rae", "sac_rae": "sac_rae", "crl": "crl"}
TABLE7_BASELINES = {"autoaugment": "SAC + RAE + AutoAugment", "drac": "SAC + RAE + DrAC", "se": "SAC + RAE + SE"}
"""Table 7's other techniques as the paper names them; a report prints the paper's row alone for those not
evaluated. (Our own policies' names come from the objective and finetune-method registries.)"""


def split_arm(label: str) -> tuple[str, str]:
    """``rae-flown-frozen-last`` -> (``rae-flown``, ``frozen-last``): an arm is labelled by its method, then what
    it trains (and ``-last``). Names hold hyphens, so the method is the longest registered objective or finetune
    method the label starts with; a label with none splits at its first hyphen."""
    names = [name for name in (*OBJECTIVES.names(), *METHODS.names()) if label == name or label.startswith(name + "-")]
    if names:
        method = max(names, key=len)
        return method, label[len(method) + 1:]
    method, _, rest = label.partition("-")
    return method, rest


def arm_method(label: str) -> str:
    """``crl-frozen`` -> ``crl``, ``rae-flown-frozen`` -> ``rae-flown``."""
    return split_arm(label)[0]


def is_rae_arm(label: str) -> bool:
    """A SAC + RAE arm (all views or the paper's flown view): what the paper's tables compare CRL against."""
    return MAIN_METHODS.get(arm_method(label)) == "sac_rae"


def paper_row(suite: str, scenario: str, label: str) -> list[float] | None:
    """The paper's numbers for our ``label`` in ``scenario`` of ``suite``, or None where it printed none."""
    label = arm_method(label)
    if suite == "shapes":
        method = MAIN_METHODS.get(label)
        return PAPER["table5_shapes"].get(scenario, {}).get(method) if method else None
    if suite == "weather":
        method = MAIN_METHODS.get(label)
        return PAPER["table6_weather_cube"].get(scenario, {}).get(method) if method else None
    if suite == "cuboids":
        if label in TABLE7_BASELINES:
            return PAPER["table7_methods_four_cuboids"][label]
        method = OBJECTIVES.get(label).paper_ablation_row if label in OBJECTIVES else None
        return PAPER["table8_ablation"].get(method) if method else None
    return None


def paper_success_at(suite: str, count: int | None, label: str) -> float | None:
    """Figure 7's one quoted point: success at 14 UAVs (section 4.4)."""
    method = MAIN_METHODS.get(arm_method(label))
    if suite == "scale-uavs" and method:
        return PAPER["figure7_scalability_quoted"].get(f"uavs_{count}", {}).get(method)
    return None
