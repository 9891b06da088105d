# Built-in label sets. Each: classes (id, name, colour RGB), optional ignore ids and an
# optional map from raw ids to training ids (SemanticKITTI's learning_map).
# Colours of cityscapes19 follow the Cityscapes palette; semantickitti follows semantic-kitti.yaml.
format_version: 1
labelsets:
  cityscapes19:
    description: Cityscapes 19 evaluation classes (image segmentation)
    ignore: [255]
    classes:
      - [0, road, [128, 64, 128]]
      - [1, sidewalk, [244, 35, 232]]
      - [2, building, [70, 70, 70]]
      - [3, wall, [102, 102, 156]]
      - [4, fence, [190, 153, 153]]
      - [5, pole, [153, 153, 153]]
      - [6, traffic light, [250, 170, 30]]
      - [7, traffic sign, [220, 220, 0]]
      - [8, vegetation, [107, 142, 35]]
      - [9, terrain, [152, 251, 152]]
      - [10, sky, [70, 130, 180]]
      - [11, person, [220, 20, 60]]
      - [12, rider, [255, 0, 0]]
      - [13, car, [0, 0, 142]]
      - [14, truck, [0, 0, 70]]
      - [15, bus, [0, 60, 100]]
      - [16, train, [0, 80, 100]]
      - [17, motorcycle, [0, 0, 230]]
      - [18, bicycle, [119, 11, 32]]
      - [255, unlabeled, [0, 0, 0]]
  garage8:
    description: Underground garage classes of the human-in-the-loop semantic SLAM paper
    ignore: [7]
    classes:
      - [0, vehicle, [0, 0, 142]]
      - [1, motorcycle, [0, 0, 230]]
      - [2, pedestrian, [220, 20, 60]]
      - [3, road, [128, 64, 128]]
      - [4, column, [153, 153, 153]]
      - [5, wall, [102, 102, 156]]
      - [6, ceiling, [70, 130, 180]]
      - [7, noise, [0, 0, 0]]
  semantickitti:
    description: SemanticKITTI raw ids; learning_map gives the 19 training classes (0 ignored)
    ignore: [0]
    classes:
      - [0, unlabeled, [0, 0, 0]]
      - [1, car, [100, 150, 245]]
      - [2, bicycle, [100, 230, 245]]
      - [3, motorcycle, [30, 60, 150]]
      - [4, truck, [80, 30, 180]]
      - [5, other-vehicle, [0, 0, 255]]
      - [6, person, [255, 30, 30]]
      - [7, bicyclist, [255, 40, 200]]
      - [8, motorcyclist, [150, 30, 90]]
      - [9, road, [255, 0, 255]]
      - [10, parking, [255, 150, 255]]
      - [11, sidewalk, [75, 0, 75]]
      - [12, other-ground, [175, 0, 75]]
      - [13, building, [255, 200, 0]]
      - [14, fence, [255, 120, 50]]
      - [15, vegetation, [0, 175, 0]]
      - [16, trunk, [135, 60, 0]]
      - [17, terrain, [150, 240, 80]]
      - [18, pole, [255, 240, 150]]
      - [19, traffic-sign, [255, 0, 0]]
    raw_names:
      0: unlabeled
      1: outlier
      10: car
      11: bicycle
      13: bus
      15: motorcycle
      16: on-rails
      18: truck
      20: other-vehicle
      30: person
      31: bicyclist
      32: motorcyclist
      40: road
      44: parking
      48: sidewalk
      49: other-ground
      50: building
      51: fence
      52: other-structure
      60: lane-marking
      70: vegetation
      71: trunk
      72: terrain
      80: pole
      81: traffic-sign
      99: other-object
      252: moving-car
      253: moving-bicyclist
      254: moving-person
      255: moving-motorcyclist
      256: moving-on-rails
      257: moving-bus
      258: moving-truck
      259: moving-other-vehicle
    learning_map:
      0: 0
      1: 0
      10: 1
      11: 2
      13: 5
      15: 3
      16: 5
      18: 4
      20: 5
      30: 6
      31: 7
      32: 8
      40: 9
      44: 10
      48: 11
      49: 12
      50: 13
      51: 14
      52: 0
      60: 9
      70: 15
      71: 16
      72: 17
      80: 18
      81: 19
      99: 0
      252: 1
      253: 7
      254: 6
      255: 8
      256: 5
      257: 5
      258: 4
      259: 5
