-- Stand-in of the ArduPilot 4.5 scripting bindings the octo-ftc Lua mixer calls, with their
-- documented signatures (AP_Scripting's bindings.desc and docs.lua) and refusals
-- (AP_MotorsMatrix_Scripting_Dynamic): tests/test_ardupilot_lua.py runs the generated
-- script against it under Lua 5.3. Everything the script does is recorded in STANDIN.
--
--   Motors_dynamic:add_motor(motor_num 0..11, testing_order 0..12)   no return value;
--       ignored once init succeeded (the C++ returns false, the binding drops it)
--   Motors_dynamic:load_factors(motor_factor_table)                  no return value
--   Motors_dynamic:init(expected_num_motors 0..12) -> boolean        false without a table
--       or when the number of motors added differs
--   motor_factor_table():roll|pitch|yaw|throttle(index 0..11 [, value])  float32 fields
--   param:get(name) -> number|nil, param:set(name, v) / param:set_and_save(name, v) -> boolean
--   gcs:send_text(severity 0..7, text)   (STATUSTEXT holds 50 characters)
--   gcs:send_named_float(name, value)    (NAMED_VALUE_FLOAT names hold 10 characters)
--   millis() -> uint32 userdata with :toint()
-- A wrong argument raises a Lua error, as the generated bindings' luaL_arg checks do.

local MAX_MOTORS = 12   -- AP_MOTORS_MAX_NUM_MOTORS

local S = {
  frame_class = 17, now_ms = 0, calls = {}, texts = {}, named = {}, loads = {},
  params = { SCR_USER1 = 0.0 }, saved = {}, enabled = {}, test_order = {},
  initialised = false, had_table = false, mav_type = 'GENERIC', refused = {},
}
STANDIN = S

local function f32(v)
  return (string.unpack('<f', string.pack('<f', v)))
end

local function check_integer(v, lo, hi, what)
  if type(v) ~= 'number' then
    error(what .. ': number expected, got ' .. type(v), 3)
  end
  local i = math.tointeger(v)
  if i == nil then
    error(what .. ': number has no integer representation', 3)
  end
  if i < lo or i > hi then
    error(what .. ': out of range', 3)
  end
  return i
end

local function check_number(v, what)
  if type(v) ~= 'number' then
    error(what .. ': number expected, got ' .. type(v), 3)
  end
  return v
end

local function check_string(v, what)
  if type(v) ~= 'string' then
    error(what .. ': string expected, got ' .. type(v), 3)
  end
  return v
end

local function record(name)
  S.calls[#S.calls + 1] = name
end

-- motor_factor_table userdata
local FT = {}
FT.__index = FT
local FIELDS = { 'roll', 'pitch', 'yaw', 'throttle' }
for _, name in ipairs(FIELDS) do
  FT[name] = function(self, ...)
    if getmetatable(self) ~= FT then
      error(name .. ': motor_factor_table expected', 2)
    end
    local n = select('#', ...)
    local index, value = ...
    index = check_integer(index, 0, MAX_MOTORS - 1, name .. ' index')
    if n == 1 then
      return self.fields[name][index]
    elseif n == 2 then
      self.fields[name][index] = f32(check_number(value, name .. ' value'))
    else
      error(name .. ': 1 or 2 arguments expected', 2)
    end
  end
end

function motor_factor_table()
  local fields = {}
  for _, name in ipairs(FIELDS) do
    fields[name] = {}
    for i = 0, MAX_MOTORS - 1 do
      fields[name][i] = 0.0
    end
  end
  return setmetatable({ fields = fields }, FT)
end

-- Motors_dynamic: present only on FRAME_CLASS 17
local function check_dynamic(self)
  if S.frame_class ~= 17 then
    error('Motors_dynamic not supported (FRAME_CLASS ' .. S.frame_class .. ')', 3)
  end
  if self ~= Motors_dynamic then
    error('Motors_dynamic: call with ":"', 3)
  end
end

Motors_dynamic = {}

function Motors_dynamic:add_motor(motor_num, testing_order)
  check_dynamic(self)
  motor_num = check_integer(motor_num, 0, MAX_MOTORS - 1, 'add_motor motor_num')
  testing_order = check_integer(testing_order, 0, MAX_MOTORS, 'add_motor testing_order')
  record('add_motor')
  if S.initialised then
    S.refused[#S.refused + 1] = 'add_motor after init'
    return
  end
  S.enabled[motor_num] = true
  S.test_order[motor_num] = testing_order
end

function Motors_dynamic:load_factors(t)
  check_dynamic(self)
  if getmetatable(t) ~= FT then
    error('load_factors: motor_factor_table expected', 2)
  end
  record('load_factors')
  S.had_table = true
  local copy = {}
  for _, name in ipairs(FIELDS) do
    copy[name] = {}
    for i = 0, MAX_MOTORS - 1 do
      copy[name][i] = t.fields[name][i]
    end
  end
  S.loads[#S.loads + 1] = copy
end

function Motors_dynamic:init(expected_num_motors)
  check_dynamic(self)
  expected_num_motors = check_integer(expected_num_motors, 0, MAX_MOTORS, 'init expected_num_motors')
  record('init')
  if not S.had_table then
    S.refused[#S.refused + 1] = 'init without a table'
    return false
  end
  local n = 0
  for i = 0, MAX_MOTORS - 1 do
    if S.enabled[i] then
      n = n + 1
    end
  end
  S.initialised = (n == expected_num_motors)
  if not S.initialised then
    S.mav_type = 'GENERIC'
    S.refused[#S.refused + 1] = 'init with ' .. n .. ' motors added'
    return false
  end
  S.mav_type = (n == 8) and 'OCTOROTOR' or ('MOTORS_' .. n)
  return true
end

-- param (AP_Float parameters: float32)
param = {}

function param:get(name)
  return S.params[check_string(name, 'param:get name')]
end

function param:set(name, value)
  name = check_string(name, 'param:set name')
  check_number(value, 'param:set value')
  if S.params[name] == nil then
    return false
  end
  S.params[name] = f32(value)
  return true
end

function param:set_and_save(name, value)
  if not param.set(self, name, value) then
    return false
  end
  S.saved[name] = S.params[name]
  return true
end

-- gcs
gcs = {}

function gcs:send_text(severity, text)
  severity = check_integer(severity, 0, 7, 'send_text severity')
  text = check_string(text, 'send_text text')
  S.texts[#S.texts + 1] = { severity = severity, text = text:sub(1, 50), full = text, t_ms = S.now_ms }
end

function gcs:send_named_float(name, value)
  name = check_string(name, 'send_named_float name')
  check_number(value, 'send_named_float value')
  if #name > 10 then
    error('send_named_float: name longer than 10 characters', 2)
  end
  S.named[#S.named + 1] = { name = name, value = f32(value), t_ms = S.now_ms }
end

-- millis
local U32 = {}
U32.__index = U32
function U32:toint()
  return self.value
end

function millis()
  return setmetatable({ value = S.now_ms % (1 << 32) }, U32)
end

-- helpers for the test (not bindings)
function STANDIN_F32(v)
  return f32(v)
end
