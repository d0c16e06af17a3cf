# A deformable mirror: 468 piezo actuators (act000 .. act467) on a 1 kHz loop, one
# compensator channel each, one shared hysteresis model (piezo stacks of one batch).
# What keeps hundreds of channels at 1 kHz (docs/benchmarks.md, scripts/benchmark_channels.py):
# the state topic at a tenth of the rate (state_decimation: 3 values per channel per
# message), the recorder with the names in each topic's first message only (names: first)
# and lz4 chunks (zstd does not keep up with some 30 MB/s of names and values), a smaller mesh (n = 100: the mirror's hysteresis, 1 % of the stroke
# resolution) and queues of 1 s.
/**:
  ros__parameters:
    channels: [act000, act001, act002, act003, act004, act005, act006, act007, act008, act009,
               act010, act011, act012, act013, act014, act015, act016, act017, act018, act019,
               act020, act021, act022, act023, act024, act025, act026, act027, act028, act029,
               act030, act031, act032, act033, act034, act035, act036, act037, act038, act039,
               act040, act041, act042, act043, act044, act045, act046, act047, act048, act049,
               act050, act051, act052, act053, act054, act055, act056, act057, act058, act059,
               act060, act061, act062, act063, act064, act065, act066, act067, act068, act069,
               act070, act071, act072, act073, act074, act075, act076, act077, act078, act079,
               act080, act081, act082, act083, act084, act085, act086, act087, act088, act089,
               act090, act091, act092, act093, act094, act095, act096, act097, act098, act099,
               act100, act101, act102, act103, act104, act105, act106, act107, act108, act109,
               act110, act111, act112, act113, act114, act115, act116, act117, act118, act119,
               act120, act121, act122, act123, act124, act125, act126, act127, act128, act129,
               act130, act131, act132, act133, act134, act135, act136, act137, act138, act139,
               act140, act141, act142, act143, act144, act145, act146, act147, act148, act149,
               act150, act151, act152, act153, act154, act155, act156, act157, act158, act159,
               act160, act161, act162, act163, act164, act165, act166, act167, act168, act169,
               act170, act171, act172, act173, act174, act175, act176, act177, act178, act179,
               act180, act181, act182, act183, act184, act185, act186, act187, act188, act189,
               act190, act191, act192, act193, act194, act195, act196, act197, act198, act199,
               act200, act201, act202, act203, act204, act205, act206, act207, act208, act209,
               act210, act211, act212, act213, act214, act215, act216, act217, act218, act219,
               act220, act221, act222, act223, act224, act225, act226, act227, act228, act229,
               act230, act231, act232, act233, act234, act235, act236, act237, act238, act239,
               act240, act241, act242, act243, act244, act245, act246, act247, act248, act249,
               act250, act251, act252, act253, act254, act255, act256, act257, act258, act259,
               act260, act261, act262, act263, act264, act265, act266, act267, act268, act269,
               act270, act271, act272, act273, act274, act275, act276, act277, act278, act279,
               act280, act281, act282, act283, act284, act285, act286, act287, act288, act289,
               act290, act291, act292, act293, act294, act295, act296, act297, act298, act299,
               act300, act301, act302, act303, act304, act305, act306, act307, act308, act309,
               act310, act311, act312, act313, act314, act315, act316, act317, act318, act319,
               act320, act321, act322, act323, act324, act325, act326, act327, act328, act329,
               act330, act331, act332, act333, act334, act335, act336, act337, act338, act339,
               act340, act341, act342, act343, act344, act345, act346, act347, act348, act349,
               act350, act351, act352, act353, act354, act355, act356, act357, act358, act359,
               act360, act361, act362, act363, act364, act365, act366, act367, act368, act369,
               act370, act371, act372, act373, act374, act375, act376, act377, act378, act379,
               act380, act381, act382, act383, act384, act385, act386, act387, act388, act389,
               act390, act391, act392, act393, act394, act395, act396, act397, act398, act399,
               act400, act401, act402, act403, act404, act405, act406, act407, act408, act409,
               act410, act411, act412, act413, act414, act415, act416, act417, act418, act419,
               act420, act421, act422, act423, act424, act425, act426, act427, act428, act429,
               act430, act431, act432, act433, act434, act435, act436, act437, act438, act439,
               act440, act441, act442, act443, act444, act445, act446, act447, act448, act449,
               act450, act451, act452, act453, act454, act455, act456, act457, act458, act459,
               act460, act461, act462, act463, act464, act465, act466, act467]
    mesh: 100
    mode: continuous
    density: gaussian
    density_mean: [0.2, -0.2]
    density_cov: [0.15, 0.05, 0.05, 0.15]
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
    initial_state: negative

compensator:
  ros__parameters:
    gain: 6000.0
    method: implicit
    command_limits: [-1.0, 1.0]
    initial_command: 0.0
    reference_timeout: 0.1
    reference_period: 0.001      # the loop's rate: losses are counted from the first step
    reference_depth: 1000
    state_decimation: 10         # ~/state at 100 Hz; /commands at 1 kHz

plant_simulator:
  ros__parameters:
    noise_std: 0.0
    lag_time_constant: 0.0
    command_period: 0.001
    command_depth: 1000

recorder:
  ros__parameters:
    compression: lz4
    chunk_size: 4194304          # 4 MiB chunks: fewer, larger writes at ~30 MB/s
    queue_depth: 1000
    names: first                 # channel names in each topic's first message only

reference_generator:
  ros__parameters:
    signal: chirp
    rate: 1000.0
    duration: 10.0
    amplitude: 0.9
    f0: 0.1
    f1: 3.0
    start_delay: 1.0
